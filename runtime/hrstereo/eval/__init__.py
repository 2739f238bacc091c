"""Evaluation: Middlebury disparity metrics and point-cloud accuracy against a reference scan."""
