"""Training loop: warm-up with a disparity-only loss, then the uncertainty loss; resumable.

A run lives in one folder: ``last.pt`` (model, optimizer, scaler, iteration; written every few
minutes, on SIGTERM/SIGINT and at the end), ``warmup.pt`` (the state when the loss switches, so a
diverging uncertainty phase can be restarted from it), ``train.csv`` and ``val.csv``.
SIGSTOP/SIGCONT need no handling: the loop simply pauses.
"""
from __future__ import annotations

import csv
import dataclasses
import logging
import os
import signal
import sys
import time

import torch
from tqdm import tqdm

from .augment import Augment
from .data import Synthetic, parse_data_spec
from .loss import psmnu_loss, valid_mask
from .metrics import stereo_metrics, summarise
from .model import build_model

__all__ = ["train", "validate", "save_checkpoint", "load_checkpoint", "pick_device"]

_log = logging.getLogger(__name__)
VAL_SEED = 999  # synthetic validation scenes never overlap the training stream (seed 0.. by default)


def pick_device(name="auto"):
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def save_checkpoint(path, model, optimizer, scaler, iteration, meta, **extra):
    """Write a checkpoint atomically; ``extra`` entries are stored beside the standard ones
    (``sigma_scale``, ``adapt_iteration``)."""
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(),
             "scaler": scaler.state_dict() if scaler is not None else None,
             "iteration": int(iteration), "config": model.cfg.name,
             "model_config": dataclasses.asdict(model.cfg), "meta": dict(meta), **extra}
    tmp = f"{path}.tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)  # a SIGKILL mid-write never leaves a truncated checkpoint behind


def load_checkpoint(path, map_location="cpu"):
    return torch.load(path, map_location=map_location, weights_only=False)


def validation_set(n=12, size=(256, 384), max_disparity=120.0):
    """Fixed synthetic validation scenes (no augmentation beyond the generator's photometry)."""
    ds = Synthetic(size=size, max_disparity=max_disparity, seed=VAL_SEED)
    return [ds.get(k) for k in range(n)]


@torch.no_grad()
def validate(model, samples, device, max_disparity):
    """Metrics pooled over ``samples``: epe, bad2, cov3 (|err| <= 3 sigma), spearman."""
    was_training = model.training
    model.eval()
    rows = []
    for s in samples:
        disp, delta = model(s["left"][None].to(device), s["right"][None].to(device))
        gt = s["disparity"].numpy()
        mask = valid_mask(s["disparity"], max_disparity).numpy()
        sigma = torch.exp(0.5 * delta.float())[0].cpu().numpy()
        rows.append(stereo_metrics(disp.float()[0].cpu().numpy(), sigma, gt, mask))
    model.train(was_training)
    return summarise(rows)


class _ThreadGovernor:
    """Chooses 1 or 2 intra-op threads from what other processes use of the CPU.

    On a shared 2-core machine a 2-thread step waits in every parallel region for the thread that
    shares its core with someone else; measured here, a step went from 2.3 s to 13 s. One thread
    then runs ~2x faster than two, so the loop re-decides every few steps.
    """

    def __init__(self, max_threads):
        self.max_threads = max_threads
        self._last = self._sample()

    @staticmethod
    def _sample():
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:]]
        t = os.times()
        return time.monotonic(), sum(v) - v[3] - v[4], t.user + t.system

    def update(self):
        now = self._sample()
        wall = now[0] - self._last[0]
        if wall <= 0:
            return torch.get_num_threads()
        busy = (now[1] - self._last[1]) / os.sysconf("SC_CLK_TCK") / wall
        own = (now[2] - self._last[2]) / wall
        self._last = now
        threads = 1 if busy - own > 0.5 else self.max_threads
        if threads != torch.get_num_threads():
            _log.info("others use %.1f cores: %d intra-op thread(s)", busy - own, threads)
            torch.set_num_threads(threads)
        return threads


class _StopFlag:
    """Turns SIGTERM/SIGINT into a flag the loop polls, so it can checkpoint before exiting."""

    def __init__(self):
        self.set = False
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, self._handle)

    def _handle(self, signum, frame):
        _log.warning("signal %d: checkpointing and stopping", signum)
        self.set = True


def _csv_writer(path, fields):
    new = not os.path.exists(path)
    f = open(path, "a", newline="")
    w = csv.DictWriter(f, fieldnames=fields)
    if new:
        w.writeheader()
    return f, w


def train(opts):
    """Run training as described by the parsed CLI options (see :mod:`psmnu.cli`)."""
    torch.manual_seed(opts.seed)
    torch.set_num_threads(abs(opts.threads))
    governor = _ThreadGovernor(-opts.threads) if opts.threads < 0 and os.path.exists("/proc/stat") else None
    # Denormal floats appear in the 3D convolutions after a few steps and slow CPU training ~5x.
    torch.set_flush_denormal(True)
    device = pick_device(opts.device)
    amp = device.type == "cuda"
    os.makedirs(opts.out, exist_ok=True)
    model = build_model(opts.config).to(device)
    max_disp = model.cfg.max_disparity
    optimizer = torch.optim.Adam(model.parameters(), lr=opts.lr, betas=(0.9, 0.999))
    scaler = torch.amp.GradScaler("cuda") if amp else None
    start = 0
    last = os.path.join(opts.out, "last.pt")
    frozen_bn, init_record = False, {}
    if getattr(opts, "init", None) and not (opts.resume and os.path.exists(last)):
        # a trained model to start from (weights only; a fresh optimizer); one read back from
        # ONNX has its batch norms folded and trains with them frozen (psmnu.from_onnx)
        from .export import load_source
        init, init_state = load_source(opts.init)
        if init.cfg != model.cfg:
            raise ValueError(f"--init {opts.init} is a {init.cfg.name} model with max disparity "
                             f"{init.cfg.max_disparity}, not --config {opts.config}'s")
        model.load_state_dict(init.state_dict())
        frozen_bn = str(opts.init).endswith(".onnx") or init_state.get("meta", {}).get(
            "batch_norm_frozen", False)
        init_record = {"init": os.path.basename(str(opts.init)),
                       "init_iterations": int(init_state.get("iteration", 0)),
                       "init_data": init_state.get("meta", {}).get("data")}
        if init_state.get("sigma_scale") is not None:  # until a new fit, the source's
            init_record["sigma_scale"] = float(init_state["sigma_scale"])
        _log.info("initialised from %s%s", opts.init, " (batch norms frozen)" if frozen_bn else "")
    if opts.resume and os.path.exists(last):
        state = load_checkpoint(last, device)
        model.load_state_dict(state["model"])
        frozen_bn = state.get("meta", {}).get("batch_norm_frozen", False)
        init_record = {k: state[k] for k in ("sigma_scale",) if state.get(k) is not None}
        init_record.update({k: state["meta"][k] for k in ("init", "init_iterations", "init_data")
                            if k in state.get("meta", {})})
        optimizer.load_state_dict(state["optimizer"])
        if scaler is not None and state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        start = state["iteration"]
        _log.info("resumed %s at iteration %d", last, start)
    for g in optimizer.param_groups:  # the command line's lr wins on resume (manual decay)
        g["lr"] = opts.lr

    data_max = opts.synth_max_disparity
    augment = Augment(crop=tuple(opts.crop))
    dataset = parse_data_spec(opts.data, augment=augment, crop=tuple(opts.crop),
                              max_disparity=data_max, seed=opts.seed)
    val = validation_set(opts.val_scenes, max_disparity=data_max)
    meta = {"data": opts.data, "crop": list(opts.crop), "batch": opts.batch, "loss": opts.loss,
            "warmup_iters": opts.warmup_iters, "seed": opts.seed, "command": " ".join(sys.argv),
            "batch_norm_frozen": frozen_bn,
            **{k: v for k, v in init_record.items() if k != "sigma_scale"}}
    extra = {k: v for k, v in init_record.items() if k == "sigma_scale"}
    deadline = (time.monotonic() + 60 * opts.max_minutes
                if getattr(opts, "max_minutes", None) is not None else None)

    def train_mode():
        model.train()
        if frozen_bn:
            from .from_onnx import freeze_batch_norm
            freeze_batch_norm(model)
    tf, tw = _csv_writer(os.path.join(opts.out, "train.csv"),
                         ["iteration", "loss_kind", "loss", "epe", "delta", "lr", "s_per_it", "wall"])
    vf, vw = _csv_writer(os.path.join(opts.out, "val.csv"),
                         ["iteration", "epe", "bad2", "cov3", "spearman", "wall"])
    stop = _StopFlag()
    train_mode()
    t_ckpt = time.monotonic()
    t0 = time.time()
    bar = tqdm(range(start, opts.iters), initial=start, total=opts.iters, file=sys.stderr,
               mininterval=1.0 if sys.stderr.isatty() else 60.0, dynamic_ncols=True)
    it = start
    for it in bar:
        if it == opts.warmup_iters and opts.warmup_iters > 0:
            save_checkpoint(os.path.join(opts.out, "warmup.pt"), model, optimizer, scaler, it, meta,
                            **extra)
        kind = "warmup" if it < opts.warmup_iters else opts.loss
        t_it = time.monotonic()
        items = [dataset.get(it * opts.batch + j) for j in range(opts.batch)]
        left = torch.stack([s["left"] for s in items]).to(device)
        right = torch.stack([s["right"] for s in items]).to(device)
        gt = torch.stack([s["disparity"] for s in items]).to(device)
        with torch.autocast(device.type, dtype=torch.float16, enabled=amp):
            disps, deltas = model(left, right)
        disps = [d.float() for d in disps]
        deltas = [u.float() for u in deltas]
        loss = psmnu_loss(disps, deltas, gt, max_disp, kind)
        optimizer.zero_grad(set_to_none=True)
        if scaler is not None:
            scaler.scale(loss).backward()
            scaler.unscale_(optimizer)
        else:
            loss.backward()
        if opts.grad_clip > 0:
            torch.nn.utils.clip_grad_norm_(model.parameters(), opts.grad_clip)
        if scaler is not None:
            scaler.step(optimizer)
            scaler.update()
        else:
            optimizer.step()
        with torch.no_grad():
            mask = valid_mask(gt, max_disp)
            epe = float((disps[-1] - gt)[mask].abs().mean()) if mask.any() else float("nan")
            dmean = float(deltas[-1][mask].mean()) if mask.any() else float("nan")
        loss_value = float(loss.detach())
        bar.set_postfix(loss=f"{loss_value:.3f}", epe=f"{epe:.2f}", kind=kind, refresh=False)
        if governor is not None and it % 3 == 0:
            governor.update()
        if it % 10 == 0:
            tw.writerow({"iteration": it, "loss_kind": kind, "loss": f"{loss_value:.5f}",
                         "epe": f"{epe:.4f}", "delta": f"{dmean:.4f}", "lr": opts.lr,
                         "s_per_it": f"{time.monotonic() - t_it:.3f}", "wall": f"{time.time() - t0:.1f}"})
            tf.flush()
        if opts.val_every > 0 and (it + 1) % opts.val_every == 0:
            m = validate(model, val, device, max_disp)
            train_mode()
            vw.writerow({"iteration": it + 1, "epe": f"{m['epe']:.4f}", "bad2": f"{m['bad2']:.2f}",
                         "cov3": f"{m['cov3_pooled']:.2f}", "spearman": f"{m['spearman_pooled']:.4f}",
                         "wall": f"{time.time() - t0:.1f}"})
            vf.flush()
            _log.info("val @%d: epe %.3f bad2 %.1f%% cov3 %.1f%% spearman %.3f", it + 1, m["epe"],
                      m["bad2"], m["cov3_pooled"], m["spearman_pooled"])
        out_of_time = deadline is not None and time.monotonic() > deadline
        if stop.set or out_of_time or time.monotonic() - t_ckpt > 60 * opts.ckpt_minutes:
            save_checkpoint(last, model, optimizer, scaler, it + 1, meta, **extra)
            t_ckpt = time.monotonic()
            if stop.set or out_of_time:
                if out_of_time:
                    _log.info("--max-minutes %g reached", opts.max_minutes)
                break
    else:
        it = opts.iters - 1
    save_checkpoint(last, model, optimizer, scaler, it + 1, meta, **extra)
    bar.close()
    tf.close()
    vf.close()
    _log.info("stopped at iteration %d after %.0f s", it + 1, time.time() - t0)
    return it + 1
