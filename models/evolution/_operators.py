"""The genetic operators, after Todd and Latham, as pure functions of numpy arrays.

Every function takes gene vectors as rows of float arrays and returns new ones;
none keeps state.  Randomness comes only from the ``numpy.random.Generator``
passed in, so a seeded generator gives the same variants.

- :func:`mutate`: ``V_mut = V_state + rate * rand * V_scale``, ``rand`` uniform in
  [-1, 1] per drawing unit (a gene, or a whole group), times each gene's sign,
  reflected into each gene's tolerance bounds (:func:`reflect`): a step that would
  leave the bounds folds back from them instead of stopping on them, so a high rate
  spreads the genes over their range rather than piling them up on its ends.
- :func:`steer`: ``V_dir = B * V_dir + sum_i A_i (V_mut_i - V_state)``; the next
  centre is ``V_state + V_dir``, clipped to the bounds.
- :func:`mate_select`: each drawing unit of a child from one randomly chosen parent.
- :func:`mate_average`: the weighted average of two or more parents.

Sums run in a fixed order, one parent after another, so a vector whose mirrored
genes are exact negatives of each other yields children that are too.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _units(size: int, units: np.ndarray | None) -> tuple[np.ndarray, int]:
    idx = np.arange(size, dtype=np.int64) if units is None else np.asarray(units, dtype=np.int64)
    if idx.shape != (size,):
        raise ValueError(f"evolution: {idx.shape[0]} drawing units for {size} genes")
    return idx, int(idx.max()) + 1 if size else 0


def reflect(x: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """``x`` folded into [lower, upper] by reflection at the bounds (elementwise).

    With w = upper - lower and y = (x - lower) mod 2w, the result is lower + y for
    y <= w and lower + 2w - y beyond: a point inside is unchanged, one a distance d
    past a bound comes back d inside it (several times over for long steps).  A
    gene with w = 0 is its bound.  The fold is odd about the middle of the range,
    so genes with mirrored bounds stay mirror images.
    """
    x = np.asarray(x, dtype=float)
    lo = np.broadcast_to(np.asarray(lower, dtype=float), x.shape)
    hi = np.broadcast_to(np.asarray(upper, dtype=float), x.shape)
    w = hi - lo
    inside = (x >= lo) & (x <= hi)
    if inside.all():
        return x.copy()
    out = np.where(inside, x, np.where(x > hi, hi, lo))  # the nearest bound, for ranges too narrow to fold in
    fold = ~inside & (0.5 * w > 0)  # a range of a denormal's width has no half: its bounds are as good as one
    mid, half = 0.5 * (lo[fold] + hi[fold]), 0.5 * w[fold]
    # the offset u from the middle folded by a triangle wave of period 4 half, computed on |u| so that it is
    # exactly odd in u (mirrored genes stay exact mirror images)
    u = x[fold] - mid
    a = np.abs(u)
    folded = np.abs(np.mod(a + half, 4.0 * half) - 2.0 * half) - half  # -a for a <= half
    out[fold] = np.clip(mid - np.sign(u) * folded, lo[fold], hi[fold])
    return out


def mutate(centre: np.ndarray, scale: np.ndarray, lower: np.ndarray, upper: np.ndarray, *, rate: float,
           rng: np.random.Generator, count: int, units: np.ndarray | None = None,
           sign: np.ndarray | None = None, locked: np.ndarray | None = None) -> np.ndarray:
    """``count`` mutants (count, G) of ``centre`` (G,).

    ``units[g]`` is the drawing unit of gene g (genes of a group share one);
    ``sign[g]`` (±1) multiplies the unit's draw for gene g, which keeps mirrored
    genes mirrored.  Each mutant is reflected into [lower, upper] (:func:`reflect`);
    where ``centre + rate * rand * scale`` lies inside the bounds that is Eq 3-1
    exactly.  Genes where ``locked`` (bool, G) is true keep the centre's value.
    The draws are made for every unit whatever is locked, so locking a gene does
    not change the others' variants.
    """
    c = np.asarray(centre, dtype=float)
    idx, n_units = _units(c.size, units)
    r = rng.uniform(-1.0, 1.0, size=(count, n_units))[:, idx]
    if sign is not None:
        r = r * np.asarray(sign, dtype=float)
    out = reflect(c[None, :] + rate * r * np.asarray(scale, dtype=float)[None, :], lower, upper)
    if locked is not None and np.any(locked):
        out[:, np.asarray(locked, dtype=bool)] = c[np.asarray(locked, dtype=bool)]
    return out


def steer(state: np.ndarray, direction: np.ndarray, variants: np.ndarray, weights: Sequence[float], *,
          momentum: float, lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(the new direction V_dir, the next centre clip(V_state + V_dir)).

    ``variants`` (n, G) are the ranked mutants, ``weights`` their A_i: > 0 for
    liked, < 0 for disliked; ``momentum`` is B, the share of the old direction kept.
    """
    s = np.asarray(state, dtype=float)
    v = np.atleast_2d(np.asarray(variants, dtype=float))
    if len(weights) != v.shape[0]:
        raise ValueError(f"evolution: {len(weights)} weights for {v.shape[0]} ranked variants")
    new = momentum * np.asarray(direction, dtype=float)
    for a, row in zip(weights, v):
        new = new + float(a) * (row - s)
    return new, np.clip(s + new, lower, upper)


def mate_select(parents: np.ndarray, *, rng: np.random.Generator, count: int,
                units: np.ndarray | None = None) -> np.ndarray:
    """``count`` children (count, G): each drawing unit copied whole from one random parent."""
    p = np.atleast_2d(np.asarray(parents, dtype=float))
    if p.shape[0] < 2:
        raise ValueError("evolution: mating needs two or more parents")
    idx, n_units = _units(p.shape[1], units)
    choice = rng.integers(0, p.shape[0], size=(count, n_units))[:, idx]
    return p[choice, np.arange(p.shape[1])[None, :]]


def mate_average(parents: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """The child sum_i w_i P_i / sum_i w_i (G,) of two or more parents; weights >= 0, not all 0."""
    p = np.atleast_2d(np.asarray(parents, dtype=float))
    w = np.asarray(weights, dtype=float)
    if p.shape[0] < 2:
        raise ValueError("evolution: mating needs two or more parents")
    if w.shape != (p.shape[0],):
        raise ValueError(f"evolution: {w.size} weights for {p.shape[0]} parents")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or w.sum() <= 0:
        raise ValueError(f"evolution: weights {w.tolist()} must be finite, >= 0 and not all 0")
    w = w / w.max()  # first to the largest, so that tiny (even subnormal) weights keep their proportions
    w = w / w.sum()
    child = np.zeros(p.shape[1])
    for wi, row in zip(w, p):
        child = child + wi * row
    return child
