"""What a cluster's examples cover, and how far a target lies outside it (solve hints).

The cover of a constraint is the convex hull of the examples' features at their
parameterization frames, in the constraint's own units (metres for points, chordal angle
for directions and orientations; for a height range the interval of the examples'
heights). Blends reach roughly that hull, so a target far outside it cannot be met however
the weights are chosen: the solve says so, with the distance, instead of a bare
`reached=False`. A target that lands inside the cover once read as a Y-up point
((x, y, z) -> (x, -z, y), as Blender's importers convert) is flagged as probably given in
the wrong space.
"""

import numpy as np

from .rbf import default_sigma

# A target counts as outside the cover when it lies beyond the examples' typical spacing
# (their mean nearest-neighbour distance): nearer than that, a blend's curvature can still
# reach past the hull, and a miss is the optimizer's or k's, not the cluster's.
OUTSIDE_SPACINGS = 1.0


def hull_distance(points, query, max_iterations=100):
    """Euclidean distance from `query` (d,) to the convex hull of `points` (N, d).

    Wolfe's minimum-norm-point algorithm on points - query: exact, a few small linear
    solves (the hulls here have tens of points in at most 9 dimensions).
    """
    p = np.asarray(points, dtype=float) - np.asarray(query, dtype=float)
    if len(p) == 1:
        return float(np.linalg.norm(p[0]))
    scale = float(np.max(np.sum(p * p, axis=1))) + 1e-300
    active = [int(np.argmin(np.sum(p * p, axis=1)))]
    lam = np.array([1.0])
    x = p[active[0]]
    for _ in range(max_iterations):
        j = int(np.argmin(p @ x))
        if x @ x - x @ p[j] <= 1e-12 * scale or j in active:
            break
        active.append(j)
        lam = np.append(lam, 0.0)
        for _minor in range(len(p) + 1):
            a = p[active]
            m = len(active)
            kkt = np.zeros((m + 1, m + 1))
            kkt[:m, :m] = a @ a.T
            kkt[:m, m] = kkt[m, :m] = 1.0
            rhs = np.zeros(m + 1)
            rhs[m] = 1.0
            try:
                alpha = np.linalg.solve(kkt, rhs)[:m]
            except np.linalg.LinAlgError:  # affinely dependent points: any least-squares answer
                alpha = np.linalg.lstsq(kkt, rhs, rcond=None)[0][:m]
            if np.all(alpha > 1e-12):
                lam = alpha
                break
            # Step from lam toward alpha until the first coefficient reaches zero; drop it.
            falling = (alpha <= 1e-12) & (lam - alpha > 1e-15)
            theta = np.min(lam[falling] / (lam[falling] - alpha[falling])) if falling.any() else 1.0
            lam = lam + theta * (alpha - lam)
            keep = lam > 1e-12
            active = [i for i, k in zip(active, keep) if k]
            lam = lam[keep] / lam[keep].sum()
        x = lam @ p[active]
    return float(np.linalg.norm(x))


def y_up_to_z_up(points):
    """(..., 3) points read as Y-up, in Blender's Z-up frame: (x, y, z) -> (x, -z, y)."""
    points = np.asarray(points, dtype=float)
    return np.stack((points[..., 0], -points[..., 2], points[..., 1]), axis=-1)


class Cover:
    """The examples' cover per constraint, prepared once per InverseBlender.

    constraints: a ConstraintSet; example_world: its per-example world vectors (N, n, 3)
    per effector (`InverseBlender.example_world`).
    """

    def __init__(self, constraints, example_world):
        self.constraints = constraints
        self.example_world = example_world
        self.parts = []
        for c, (effector, slot) in zip(constraints.constraints, constraints._slots):
            vectors = example_world[effector][..., slot, :]
            if c.feature_size:
                features = c.features(vectors)
            else:
                features = c.spread_features(vectors)  # height range: the heights
            spacing = float(default_sigma(features)) if len(features) > 1 else 0.0
            self.parts.append((c, vectors, features, spacing))
        self.spacings = np.array([part[3] for part in self.parts])

    def distances(self, target):
        """Distance of one flat target (target_size,) to the cover, per constraint (units)."""
        out = np.zeros(len(self.parts))
        for i, ((c, vectors, features, _), ts) in enumerate(zip(self.parts, self.constraints.target_slices)):
            t = target[ts]
            if c.feature_size:
                out[i] = hull_distance(features, c.target_features(t, vectors))
            else:
                # Height range: the gap between the examples' heights and the allowed band.
                low, high = t[2] + c.low, t[2] + c.high
                out[i] = max(features.min() - high, low - features.max(), 0.0)
        return out

    def outside(self, distances, tolerance):
        """True when some constraint's distance exceeds the examples' spacing (and the tolerance)."""
        return bool(np.any(distances > np.maximum(OUTSIDE_SPACINGS * self.spacings, tolerance)))

    def y_up_target(self, target):
        """The target with every 3-D point part read as Y-up, or None when it has none."""
        converted = np.array(target, dtype=float)
        touched = False
        for c, ts in zip(self.constraints.constraints, self.constraints.target_slices):
            if c.target_size == 3:
                converted[ts] = y_up_to_z_up(converted[ts])
                touched = True
        return converted if touched else None

    def hint(self, target, errors, reached, tolerance):
        """(outside, distances (n_c,), y_up_suspected, message) for one solved target."""
        n = len(self.parts)
        if reached:
            return False, np.zeros(n), False, ""
        distances = self.distances(target)
        outside = self.outside(distances, tolerance)
        worst = int(np.argmax(distances / np.maximum(self.spacings, tolerance)))
        c = self.parts[worst][0]
        unit = "m" if c.kind in ("position", "planar", "height range") else "(chordal rad)"
        if not outside:
            message = (f"not reached: the target is within what the examples cover, but the closest "
                       f"blend of the {c.kind} constraint on '{c.effector}' misses by "
                       f"{float(np.max(errors)):.4g}; raise k or record an example near the target")
            return False, distances, False, message
        message = (f"target is {distances[worst]:.3g} {unit} outside what the examples cover "
                   f"({c.kind} constraint on '{c.effector}'; examples are {self.spacings[worst]:.3g} "
                   f"{unit} apart); the closest blend misses by {float(np.max(errors)):.4g}")
        y_up = False
        converted = self.y_up_target(target)
        if converted is not None and not self.outside(self.distances(converted), tolerance):
            y_up = True
            message += ("; read as a Y-up point it would be inside the cover: convert it to Blender's "
                        "Z-up space, (x, y, z) -> (x, -z, y)")
        return True, distances, y_up, message


class CoverHint:
    """The hint of one solved target, worked out the first time it is asked for.

    Solving never pays for it: measuring the cover costs more than a solve, and most
    callers only look when a target was missed.
    """

    __slots__ = ("cover", "target", "errors", "reached", "tolerance", "_value")

    def __init__(self, cover, target, errors, reached, tolerance):
        self.cover, self.target, self.errors = cover, target, errors
        self.reached, self.tolerance = bool(reached), tolerance
        self._value = None

    @property
    def value(self):
        """(outside, distances (n_c,), y_up_suspected, message), see `Cover.hint`."""
        if self._value is None:
            self._value = self.cover.hint(self.target, self.errors, self.reached, self.tolerance)
        return self._value
