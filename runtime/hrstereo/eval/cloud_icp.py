"""Rigid transforms for cloud-eval: reading and checking a 4x4, and point-to-plane ICP refinement.

The transform takes the predicted cloud into the reference frame: ``p_ref = R @ p + t``.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ..errors import ConfigError
from .cloud import BATCH, ReferenceIndex, check_cloud

_log = logging.getLogger(__name__)

#: Largest |R^T R - I| entry (and |det R - 1|) a rigid transform may show: what 6 printed
#: decimals leave, far below any scale (1e-5 is 10 um over 1 m) or shear that would matter.
RIGID_TOL = 1e-5
#: Predicted points ICP fits at most (a uniform random subset): enough for 6 parameters.
ICP_SAMPLE = 50_000
#: ICP uses only points whose reference ball is flat (surface variation at most this; a
#: right-angled edge gives about 0.1, a plane with 1 mm noise in a 5 cm ball 0.001): on an edge
#: the fitted plane cuts the corner and its residuals pull the fit off.
ICP_MAX_VARIATION = 0.01


def check_rigid(transform, name="transform"):
    """The (4, 4) float64 rigid transform, its rotation snapped onto the nearest rotation.

    Raises
    ------
    ConfigError
        If it is not 4x4, not finite, its last row is not ``0 0 0 1``, its rotation part is not
        orthonormal (scale or shear) or it is a reflection (det -1), each within
        :data:`RIGID_TOL`.
    """
    t = np.asarray(transform, np.float64)
    if t.shape != (4, 4):
        raise ConfigError(f"{name} must be a 4x4 matrix, got shape {t.shape}")
    if not np.isfinite(t).all():
        raise ConfigError(f"{name} has non-finite entries")
    if np.abs(t[3] - [0, 0, 0, 1]).max() > RIGID_TOL:
        raise ConfigError(f"{name} is not rigid: its last row must be 0 0 0 1, got {t[3].tolist()}")
    r = t[:3, :3]
    ortho = np.abs(r.T @ r - np.eye(3)).max()
    if ortho > RIGID_TOL:
        raise ConfigError(f"{name} is not rigid: its rotation part is not orthonormal "
                          f"(max |R^T R - I| = {ortho:.3g}, tolerance {RIGID_TOL:g}); a scale "
                          "or shear cannot be used")
    det = np.linalg.det(r)
    if abs(det - 1) > RIGID_TOL:
        raise ConfigError(f"{name} is not rigid: det R = {det:.6g} (a reflection); a rotation has "
                          "det +1")
    u, _, vt = np.linalg.svd(r)  # the nearest rotation: removes the printed digits' round-off
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = u @ vt, t[:3, 3]
    return out


def read_transform(path):
    """Read a rigid 4x4 transform from a text file: 4 lines of 4 numbers (spaces or commas,
    ``#`` comments), as CloudCompare, Open3D (``np.savetxt``) and ROS tools write it.

    Raises
    ------
    ConfigError
        If the file does not hold exactly 16 numbers in 4 rows, or they are not rigid
        (:func:`check_rigid`).
    OSError
        If it cannot be read.
    """
    with open(path) as f:
        rows = [ln.split("#")[0].replace(",", " ").split() for ln in f]
    rows = [r for r in rows if r]
    try:
        t = np.array([[float(v) for v in r] for r in rows]) if rows else np.empty((0, 0))
    except ValueError:
        raise ConfigError(f"{path}: a transform must hold numbers only") from None
    if t.ndim != 2 or t.shape != (4, 4):
        raise ConfigError(f"{path}: a transform must be 4 lines of 4 numbers, got "
                          f"{[len(r) for r in rows]} numbers per line")
    return check_rigid(t, f"transform {path}")


def apply(transform, points):
    """``points @ R.T + t`` as (N, 3) float64."""
    t = np.asarray(transform, np.float64)
    return np.asarray(points, np.float64) @ t[:3, :3].T + t[:3, 3]


def rotation_angle_deg(transform):
    """Angle of the rotation part of a 4x4 in degrees."""
    c = (np.trace(np.asarray(transform)[:3, :3]) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


@dataclass(frozen=True)
class IcpResult:
    """The refined transform and the correction it applied on top of the initial one.

    ``correction @ initial == transform``; ``angle_deg`` and ``translation`` (m) describe the
    correction; ``rms_before`` / ``rms_after`` are the point-to-plane RMS (m) of the matched
    sample; ``rank`` is how many of the 6 degrees of freedom the geometry pins down (a single
    plane leaves 3 free, which ICP then leaves unchanged).
    """

    transform: np.ndarray
    correction: np.ndarray
    angle_deg: float
    translation: np.ndarray
    iterations: int
    converged: bool
    rms_before: float
    rms_after: float
    matched: int
    rank: int


def _residuals(index, p, radius):
    """Flat-ball points, their planes' normals, signed residuals; batched to bound memory."""
    out = []
    for a in range(0, len(p), BATCH):
        q = p[a:a + BATCH]
        pl = index.planes(q, radius)
        ok = pl.ok & (pl.variation <= ICP_MAX_VARIATION)
        out.append((q[ok], pl.normal[ok],
                    np.einsum("ij,ij->i", q[ok] - pl.centroid[ok], pl.normal[ok])))
    return tuple(np.concatenate(parts) for parts in zip(*out))


def refine_icp(points, reference, transform=None, radius=0.05, max_iterations=30,
               tolerance=1e-7, seed=0):
    """Point-to-plane ICP: refine ``transform`` so the predicted cloud sits on the reference.

    Each iteration fits the reference's local plane within ``radius`` around every sampled
    point (as :func:`hrstereo.eval.cloud.point_to_plane` does), keeps the flat ones
    (:data:`ICP_MAX_VARIATION`), then solves the linearised least squares for a small rotation
    (about the sample's centroid) and translation, with Huber weights so that the few points on
    the wrong surface do not pull.

    Parameters
    ----------
    points : (N, 3) float ndarray
        Predicted cloud in its own frame.
    reference : (M, 3) float ndarray or ReferenceIndex
    transform : (4, 4) float ndarray, optional
        Initial (approximate) transform into the reference frame; identity when absent.
    radius : float
        Neighbourhood radius (m); it also bounds how far off the initial transform may be.
    max_iterations : int
    tolerance : float
        Stop when an update rotates by less than this (rad) and moves by less than this (m).
    seed : int
        Seed of the :data:`ICP_SAMPLE`-point subset.

    Returns
    -------
    IcpResult

    Raises
    ------
    ConfigError
        If fewer than 6 sampled points find a plane (the clouds do not overlap within the radius).

    References
    ----------
    Chen and Medioni, "Object modelling by registration of multiple range images" (1992);
    K.-L. Low, "Linear least-squares optimization for point-to-plane ICP" (2004).
    """
    p = check_cloud(points, "predicted cloud")
    if not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations must be an integer >= 1, got {max_iterations!r}")
    index = reference if isinstance(reference, ReferenceIndex) else ReferenceIndex(reference)
    initial = np.eye(4) if transform is None else check_rigid(transform)
    if len(p) > ICP_SAMPLE:
        p = p[np.random.default_rng(seed).choice(len(p), ICP_SAMPLE, replace=False)]
    t = initial.copy()
    rms_before = rms = None
    converged, rank, it, matched = False, 0, 0, 0
    for it in range(1, max_iterations + 1):
        q, n, r = _residuals(index, apply(t, p), radius)
        matched = len(r)
        if matched < 6:
            raise ConfigError(f"ICP: only {matched} of {len(p)} sampled points have a flat "
                              f"reference surface within {radius} m; give a closer initial "
                              "--transform")
        rms = float(np.sqrt(np.mean(r ** 2)))
        rms_before = rms if rms_before is None else rms_before
        # Huber weights at 1.345 robust sigmas (MAD): 95% efficient on Gaussian residuals
        delta = max(1.345 * 1.4826 * float(np.median(np.abs(r))), 1e-12)
        sw = np.sqrt(np.minimum(1.0, delta / np.maximum(np.abs(r), 1e-300)))
        c = q.mean(0)  # rotate about the centroid: keeps the system well conditioned
        a = np.hstack([np.cross(q - c, n), n]) * sw[:, None]
        x, _, rank, _ = np.linalg.lstsq(a, -r * sw, rcond=1e-8)
        step = np.eye(4)
        step[:3, :3] = cv2.Rodrigues(x[:3])[0]
        step[:3, 3] = c + x[3:] - step[:3, :3] @ c
        t = step @ t
        if np.linalg.norm(x[:3]) < tolerance and np.linalg.norm(x[3:]) < tolerance:
            converged = True
            break
    q, n, r = _residuals(index, apply(t, p), radius)
    correction = t @ np.linalg.inv(initial)
    if rank < 6:
        _log.warning("ICP: the overlap pins down only %d of 6 degrees of freedom (a plane?); "
                     "the others are left as given", rank)
    if not converged:
        _log.warning("ICP did not converge in %d iterations", max_iterations)
    return IcpResult(transform=t, correction=correction, angle_deg=rotation_angle_deg(correction),
                     translation=correction[:3, 3].copy(), iterations=it, converged=converged,
                     rms_before=rms_before, rms_after=float(np.sqrt(np.mean(r ** 2))),
                     matched=len(r), rank=int(rank))
