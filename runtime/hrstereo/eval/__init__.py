"""Evaluation: Middlebury disparity metrics and point-cloud accuracy against a reference scan.

``hrstereo eval`` (Middlebury v3 metrics, the paper's Table I, figure grids, the HTML report):
``metrics`` (SDK definitions), ``datasets`` (MiddEval3, KITTI 2015, generated scenes),
``methods`` (the registry: sgbm, sgbmur, psmnu, sgbmp, ...), ``runner`` (run and score),
``tables``, ``figures``, ``html``, ``report``, ``realworld`` (field pairs, SGBM vs SGBMP) and
``command`` (the CLI). Modules are imported on use, so ``import hrstereo.eval`` stays light.
"""
