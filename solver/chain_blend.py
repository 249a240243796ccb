"""The blend and forward kinematics of a cluster's effector chains at the param frame.

`ChainBlend` is what `InverseBlender` evaluates per weight vector: built once per cluster and
constraint set, it reduces each effector's chain to the joints the examples turn
differently, so a blended pose's world vectors cost a few small matrix products,
vectorised over every weight vector an optimizer wants at once.
"""

import numpy as np

from . import quat

# Coefficients of the rotation matrix (row-major, 9) in the 16 products q_a q_b of an
# unnormalised quaternion (w, x, y, z); dividing by |q|^2 makes it exact for any length,
# which is how the blend's normalisation enters without a separate step.
_W, _X, _Y, _Z = range(4)
_QUAD = np.zeros((16, 9))
for _entry, _terms in enumerate([
    [(_W, _W, 1), (_X, _X, 1), (_Y, _Y, -1), (_Z, _Z, -1)],
    [(_X, _Y, 2), (_W, _Z, -2)],
    [(_X, _Z, 2), (_W, _Y, 2)],
    [(_X, _Y, 2), (_W, _Z, 2)],
    [(_W, _W, 1), (_X, _X, -1), (_Y, _Y, 1), (_Z, _Z, -1)],
    [(_Y, _Z, 2), (_W, _X, -2)],
    [(_X, _Z, 2), (_W, _Y, -2)],
    [(_Y, _Z, 2), (_W, _X, 2)],
    [(_W, _W, 1), (_X, _X, -1), (_Y, _Y, -1), (_Z, _Z, 1)],
]):
    for _a, _b, _c in _terms:
        _QUAD[_a * 4 + _b, _entry] += _c
# Column 9: |q|^2, so one matrix product gives the unnormalised matrix and its scale.
_QUAD = np.hstack((_QUAD, np.zeros((16, 1))))
_QUAD[[0, 5, 10, 15], 9] = 1.0


class ChainBlend:
    """Blend + forward kinematics of the effector chains at the param frame, precomputed.

    Per effector, its chain (root .. effector) is reduced once to the joints whose
    rotation differs between examples ("segments"): a joint every example holds the same
    (a hips or clavicle the examples never turn, the effector itself when only its head
    is constrained) is folded into the next segment's offset and rotations, exactly,
    because the blend is linear in the quaternions. A segment stores, per example, its
    local rotation premultiplied by the rest rotation and by the folded constants
    (N, 4), and its offset in the previous segment's frame. The world vectors of a blend
    then cost one small matrix product per segment.
    """

    def subset(self, rows):
        """The same chains for some of the examples (rows (n,)): their per-example data only.

        Joints folded as constant stay folded (constant over all examples is constant over
        any subset), so the subset's blends are the same floats a rebuild would give, up to
        rounding.
        """
        out = object.__new__(ChainBlend)
        out.__dict__.update(self.__dict__)
        out.root_positions = self.root_positions[rows]
        out.local_flat = self.local_flat[rows]
        return out

    def __init__(self, cluster, constraint_set):
        sk = cluster.skeleton
        n = cluster.n_examples
        root = 0
        root_rest = sk.rest_translations[root] + quat.rotate(sk.rest_rotations[root], cluster.param_root_translation)
        self.root_positions = np.broadcast_to(root_rest, (n, 3)).copy()  # (N, 3), joint 0
        self.effectors = list(constraint_set.effectors)
        self.is_point = {e: constraint_set.is_point[e] for e in self.effectors}
        blocks, layout = [], {}
        offset_count = 0
        for effector in self.effectors:
            chain = sk.chain(effector)
            vectors = constraint_set.local_vectors[effector]
            is_point = constraint_set.is_point[effector]
            head_only = bool(np.all(is_point == 1.0) and np.all(np.abs(vectors) < 1e-15))
            local = quat.multiply(sk.rest_rotations[chain], cluster.param_rotations[:, chain])  # (N, C, 4)
            root_here = chain[0] == root
            pending_offset = np.zeros(3) if root_here else sk.rest_translations[chain[0]].copy()
            pending_rot = quat.IDENTITY.copy()
            segments = []
            for i, joint in enumerate(chain):
                if i > 0:
                    pending_offset = pending_offset + quat.rotate(pending_rot, sk.rest_translations[joint])
                q = quat.multiply(pending_rot, local[:, i])
                constant = np.max(np.abs(q - q[:1])) < 1e-12
                if i == len(chain) - 1 and head_only:
                    constant = True  # the effector's own rotation does not move its head
                if constant:
                    pending_rot = quat.normalize(q[0])
                else:
                    segments.append((pending_offset, q))
                    pending_offset = np.zeros(3)
                    pending_rot = quat.IDENTITY.copy()
            end_vectors = quat.rotate(pending_rot, vectors) + is_point[:, None] * pending_offset
            offsets = [s[0] for s in segments]
            layout[effector] = {
                "first": offset_count,
                "count": len(segments),
                "offsets": offsets,
                "end": end_vectors.T.copy(),          # (3, n_e) in the last segment's frame
                "root": root_here,
            }
            offset_count += len(segments)
            blocks += [s[1] for s in segments]
        self.n_segments = offset_count
        self.layout = layout
        # The chains as homogeneous transforms, for `world`: segment s as the 4x4
        # [[R_s, R_s o_{s+1}], [0, 1]] (o_{s+1} the next segment's offset, zero after an
        # effector's last), so that a chain is one matrix product per segment. Every entry
        # is linear in the 16 products q_a q_b of the segment's blended quaternion; the
        # [3, 3] entry is |q|^2, and dividing by it normalises the blend.
        next_offsets = np.zeros((offset_count, 3))
        for lay in layout.values():
            for i, o in enumerate(lay["offsets"][1:]):
                next_offsets[lay["first"] + i] = o
        rotation = _QUAD[:, :9].reshape(16, 3, 3)
        homogeneous = np.zeros((offset_count, 16, 4, 4))
        homogeneous[:, :, :3, :3] = rotation
        homogeneous[:, :, :3, 3] = np.einsum("prc,sc->spr", rotation, next_offsets)
        homogeneous[:, :, 3, 3] = _QUAD[:, 9]
        self._homogeneous = homogeneous.reshape(offset_count, 16, 16)  # (S, 16, 16)
        # Per effector, what world() loops over: (name, first segment, count, end vectors
        # with their homogeneous coordinate (4, n_e), the first segment's offset * is_point
        # (3, n_e), is_point, chain starts at joint 0).
        self._chains = []
        for e, lay in layout.items():
            h = self.is_point[e]
            first_offset = lay["offsets"][0][:, None] * h if lay["count"] else None
            self._chains.append((e, lay["first"], lay["count"], np.vstack((lay["end"], h[None])), first_offset, h,
                                 lay["root"]))
        if blocks:
            self.local_flat = np.stack(blocks, axis=1).reshape(n, -1)  # (N, S*4)
        else:
            self.local_flat = np.zeros((n, 0))

    def gather(self, indices):
        """Per-target example data (T, k, ...) for chosen example indices (T, k)."""
        return self.local_flat[indices], self.root_positions[indices]

    def world(self, local_sel, root_sel, weights):
        """World vectors {effector: (..., B, n_e, 3)} of blends weights (..., B, k).

        local_sel (..., k, S*4), root_sel (..., k, 3) from `gather`; weights normalised.
        """
        root = np.matmul(weights, root_sel)                        # (..., B, 3)
        if self.n_segments:
            # A blend is a few dozen tiny operations, so their count is what costs: the
            # segments' transforms come from one product, and a chain is one per segment.
            # Segments first: the transforms are then one (B, 16) x (16, 16) product per
            # segment rather than one per segment and weight vector.
            q = np.matmul(weights, local_sel)                      # (..., B, S*4)
            q = q.reshape(q.shape[:-1] + (self.n_segments, 4)).swapaxes(-2, -3)  # (..., S, B, 4)
            products = (q[..., :, None] * q[..., None, :]).reshape(q.shape[:-1] + (16,))
            transforms = products @ self._homogeneous              # (..., S, B, 16)
            transforms /= transforms[..., 15:]
            transforms = transforms.reshape(transforms.shape[:-1] + (4, 4))  # (..., S, B, 4, 4)
        out = {}
        for effector, first, count, end, lifted, h, has_root in self._chains:
            if count:
                v = transforms[..., first + count - 1, :, :, :] @ end         # (..., B, 4, n)
                for s in range(first + count - 2, first - 1, -1):
                    v = transforms[..., s, :, :, :] @ v
                v = v[..., :3, :]
                v += lifted
            else:
                v = np.array(np.broadcast_to(end[:3], root.shape[:-1] + (3, end.shape[-1])))
            if has_root:
                v += root[..., :, None] * h
            out[effector] = v.swapaxes(-1, -2)
        return out
