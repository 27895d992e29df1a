"""Exact box geometry: the one description every terrain form is made from.

A terrain is a set of oriented boxes (``BoxSet``). The same arrays give

- the collision primitives for the physics (box shapes: centre, half extents, orientation), and
- a triangle mesh of exactly the same surface (``BoxSet.to_trimesh``) for export, viewing and the
  GPU ray casts of the height map,

and ``surface_height`` is the exact reference both are tested against: the z of the first surface a
ray cast straight down meets, with the ground plane z = 0 under everything.

Conventions: metres, right-handed, z up; quaternions are ``(x, y, z, w)`` (Warp's and Newton's order);
a box's local frame has its centre at ``centers[k]`` and axes ``R(quats[k])``; it spans
``[-half_extents[k], +half_extents[k]]`` on each local axis. Everything is float64 numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = [
    "BoxSet",
    "BoxRaycaster",
    "surface_height",
    "quat_multiply",
    "quat_from_axis_angle",
    "quat_to_matrix",
    "BOX_FACES",
    "BOX_CORNER_SIGNS",
]

# Corner k of the template box has local coordinates BOX_CORNER_SIGNS[k] * half_extents; index
# k = ix + 2 iy + 4 iz with ix, iy, iz in {0 (minus side), 1 (plus side)}.
BOX_CORNER_SIGNS = np.array(
    [[-1.0 if (k >> a) & 1 == 0 else 1.0 for a in range(3)] for k in range(8)], dtype=np.float64
)

# 12 triangles of the template box, each wound counter-clockwise seen from outside the box, so the
# right-hand normal (v1 - v0) x (v2 - v0) points out (the top face's normals point up).
BOX_FACES = np.array(
    [
        [0, 3, 1], [0, 2, 3],  # -z (bottom)
        [4, 5, 7], [4, 7, 6],  # +z (top)
        [0, 4, 6], [0, 6, 2],  # -x
        [1, 3, 7], [1, 7, 5],  # +x
        [0, 1, 5], [0, 5, 4],  # -y
        [2, 6, 7], [2, 7, 3],  # +y
    ],
    dtype=np.int64,
)

_IDENTITY_QUAT = np.array([0.0, 0.0, 0.0, 1.0])


# ---------------------------------------------------------------------------------------------------
# Quaternions (x, y, z, w)
# ---------------------------------------------------------------------------------------------------


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) xyzw quaternions (rotation b first, then a)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    ax, ay, az, aw = (a[..., i] for i in range(4))
    bx, by, bz, bw = (b[..., i] for i in range(4))
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_from_axis_angle(axis, angle) -> np.ndarray:
    """(..., 4) xyzw quaternions rotating by ``angle`` [rad] (array) about the fixed ``axis`` (3,)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = 0.5 * np.asarray(angle, dtype=np.float64)
    s = np.sin(half)[..., None]
    return np.concatenate([axis * s, np.cos(half)[..., None]], axis=-1)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices of (..., 4) xyzw unit quaternions."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = (q[..., i] for i in range(4))
    m = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    m[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    m[..., 0, 1] = 2.0 * (x * y - z * w)
    m[..., 0, 2] = 2.0 * (x * z + y * w)
    m[..., 1, 0] = 2.0 * (x * y + z * w)
    m[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    m[..., 1, 2] = 2.0 * (y * z - x * w)
    m[..., 2, 0] = 2.0 * (x * z - y * w)
    m[..., 2, 1] = 2.0 * (y * z + x * w)
    m[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return m


# ---------------------------------------------------------------------------------------------------
# BoxSet
# ---------------------------------------------------------------------------------------------------


@dataclass
class BoxSet:
    """K oriented boxes: ``centers`` (K, 3), ``half_extents`` (K, 3) > 0, ``quats`` (K, 4) xyzw unit
    quaternions, all float64. Arrays are validated (shapes, finiteness, positive extents, unit
    quaternions) and converted to float64 on construction; nothing is silently reshaped."""

    centers: np.ndarray
    half_extents: np.ndarray
    quats: np.ndarray

    def __post_init__(self) -> None:
        self.centers = np.ascontiguousarray(self.centers, dtype=np.float64)
        self.half_extents = np.ascontiguousarray(self.half_extents, dtype=np.float64)
        self.quats = np.ascontiguousarray(self.quats, dtype=np.float64)
        k = self.centers.shape[0] if self.centers.ndim == 2 else -1
        if self.centers.shape != (k, 3) or self.half_extents.shape != (k, 3) or self.quats.shape != (k, 4):
            raise ValueError(
                "BoxSet: centers and half_extents must be (K, 3) and quats (K, 4) with the same K; got "
                f"{self.centers.shape}, {self.half_extents.shape}, {self.quats.shape}"
            )
        if not (np.isfinite(self.centers).all() and np.isfinite(self.half_extents).all()
                and np.isfinite(self.quats).all()):
            raise ValueError("BoxSet: all values must be finite")
        if k and not (self.half_extents > 0.0).all():
            raise ValueError("BoxSet: half extents must be > 0 (a flat box has no volume and no mesh)")
        if k and not np.allclose(np.linalg.norm(self.quats, axis=1), 1.0, atol=1e-6):
            raise ValueError("BoxSet: quats must be unit quaternions in (x, y, z, w) order")

    # -- construction ---------------------------------------------------------------------------

    @classmethod
    def empty(cls) -> BoxSet:
        return cls(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 4)))

    @classmethod
    def create(cls, centers, half_extents, quats=None) -> BoxSet:
        """Boxes from centres and half extents; ``quats=None`` means axis-aligned (identity)."""
        centers = np.asarray(centers, dtype=np.float64).reshape(-1, 3)
        half_extents = np.asarray(half_extents, dtype=np.float64).reshape(-1, 3)
        if quats is None:
            quats = np.tile(_IDENTITY_QUAT, (centers.shape[0], 1))
        return cls(centers, half_extents, np.asarray(quats, dtype=np.float64).reshape(-1, 4))

    @classmethod
    def from_bounds(cls, lo, hi) -> BoxSet:
        """Axis-aligned boxes spanning ``lo`` (K, 3) to ``hi`` (K, 3) (min and max corners)."""
        lo = np.asarray(lo, dtype=np.float64).reshape(-1, 3)
        hi = np.asarray(hi, dtype=np.float64).reshape(-1, 3)
        return cls.create(0.5 * (lo + hi), 0.5 * (hi - lo))

    @staticmethod
    def concatenate(sets) -> BoxSet:
        sets = list(sets)
        if not sets:
            return BoxSet.empty()
        return BoxSet(
            np.concatenate([s.centers for s in sets]),
            np.concatenate([s.half_extents for s in sets]),
            np.concatenate([s.quats for s in sets]),
        )

    def __len__(self) -> int:
        return int(self.centers.shape[0])

    def subset(self, index) -> BoxSet:
        """The boxes selected by a boolean mask or an index array."""
        return BoxSet(self.centers[index], self.half_extents[index], self.quats[index])

    # -- transforms -------------------------------------------------------------------------------

    def translated(self, offset) -> BoxSet:
        return BoxSet(self.centers + np.asarray(offset, dtype=np.float64).reshape(1, 3),
                      self.half_extents.copy(), self.quats.copy())

    def rotated_z(self, angle: float) -> BoxSet:
        """All boxes rotated by ``angle`` [rad] about the world z axis through the origin."""
        c, s = np.cos(angle), np.sin(angle)
        x, y = self.centers[:, 0], self.centers[:, 1]
        centers = np.stack([c * x - s * y, s * x + c * y, self.centers[:, 2]], axis=1)
        qz = quat_from_axis_angle([0.0, 0.0, 1.0], np.float64(angle))
        return BoxSet(centers, self.half_extents.copy(), quat_multiply(qz[None, :], self.quats))

    def quarter_turned(self, k: int) -> BoxSet:
        """All boxes rotated by k * 90 degrees about the world z axis, exactly: centres are permuted
        and negated, and axis-aligned boxes stay axis-aligned (their x and y extents swap)."""
        k = int(k) % 4
        if k == 0:
            return BoxSet(self.centers.copy(), self.half_extents.copy(), self.quats.copy())
        x, y, z = self.centers[:, 0], self.centers[:, 1], self.centers[:, 2]
        centers = {1: (-y, x), 2: (-x, -y), 3: (y, -x)}[k]
        centers = np.stack([centers[0], centers[1], z], axis=1)
        half = self.half_extents.copy()
        quats = self.quats.copy()
        aligned = np.all(self.quats == _IDENTITY_QUAT, axis=1)
        if k % 2 == 1:
            half[aligned] = half[aligned][:, [1, 0, 2]]
        if (~aligned).any():
            qz = quat_from_axis_angle([0.0, 0.0, 1.0], np.float64(k * np.pi / 2))
            quats[~aligned] = quat_multiply(qz[None, :], self.quats[~aligned])
        return BoxSet(centers, half, quats)

    # -- derived geometry ---------------------------------------------------------------------------

    def rotation_matrices(self) -> np.ndarray:
        """(K, 3, 3): column a is the world direction of the box's local axis a."""
        return quat_to_matrix(self.quats)

    def corners(self) -> np.ndarray:
        """(K, 8, 3) world corners in the template order of ``BOX_CORNER_SIGNS``."""
        local = BOX_CORNER_SIGNS[None, :, :] * self.half_extents[:, None, :]
        return np.einsum("kij,kcj->kci", self.rotation_matrices(), local) + self.centers[:, None, :]

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned bounds ``(lo, hi)``, each (K, 3)."""
        ext = np.einsum("kij,kj->ki", np.abs(self.rotation_matrices()), self.half_extents)
        return self.centers - ext, self.centers + ext

    def volumes(self) -> np.ndarray:
        return 8.0 * np.prod(self.half_extents, axis=1)

    def mesh_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (8K, 3) float64, faces (12K, 3) int64)``: box k owns vertices 8k..8k+7 and
        faces 12k..12k+11 (no vertex is shared between boxes, so each box is its own closed,
        watertight component), wound counter-clockwise seen from outside."""
        vertices = self.corners().reshape(-1, 3)
        faces = (BOX_FACES[None, :, :] + 8 * np.arange(len(self), dtype=np.int64)[:, None, None]).reshape(-1, 3)
        return vertices, faces

    def to_trimesh(self):
        """A ``trimesh.Trimesh`` of exactly these boxes (see ``mesh_arrays``; nothing merged)."""
        import trimesh

        vertices, faces = self.mesh_arrays()
        return trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)


# ---------------------------------------------------------------------------------------------------
# Exact downward ray casts
# ---------------------------------------------------------------------------------------------------

_PAIRS_PER_CHUNK = 1 << 19  # (query, box) pairs tested per numpy pass: bounds the temporary memory
_AABB_PAD = 1e-9  # m: boxes are binned with slightly padded bounds so queries on a boundary see them


class BoxRaycaster:
    """Vectorised downward ray casts against a fixed ``BoxSet``.

    Boxes are binned by their xy bounds into a uniform grid of square cells; a query only tests the
    boxes of its cell, with the exact slab method in each box's local frame. Build once, query often
    (``TerrainGrid`` keeps one)."""

    def __init__(self, boxes: BoxSet, cell_size: float | None = None) -> None:
        self.num_boxes = len(boxes)
        if self.num_boxes == 0:
            return
        rot = boxes.rotation_matrices()
        self._rt = np.ascontiguousarray(np.transpose(rot, (0, 2, 1)))  # R^T: world -> local
        self._center = boxes.centers
        self._half = boxes.half_extents
        lo, hi = boxes.aabb()
        lo = lo[:, :2] - _AABB_PAD
        hi = hi[:, :2] + _AABB_PAD
        self._origin = lo.min(axis=0)
        span = float((hi.max(axis=0) - self._origin).max())
        if cell_size is None:
            cell_size = max(0.5, span / 2048.0)  # at most ~2048 x 2048 cells
        self._cell = float(cell_size)
        self._n = (np.floor((hi.max(axis=0) - self._origin) / self._cell).astype(np.int64) + 1)
        i0 = np.floor((lo - self._origin) / self._cell).astype(np.int64)
        i1 = np.floor((hi - self._origin) / self._cell).astype(np.int64)
        i0 = np.clip(i0, 0, self._n - 1)
        i1 = np.clip(i1, 0, self._n - 1)
        wx = i1[:, 0] - i0[:, 0] + 1
        wy = i1[:, 1] - i0[:, 1] + 1
        counts = wx * wy
        box = np.repeat(np.arange(self.num_boxes, dtype=np.int64), counts)
        j = np.arange(box.size, dtype=np.int64) - np.repeat(np.cumsum(counts) - counts, counts)
        cx = i0[box, 0] + j % wx[box]
        cy = i0[box, 1] + j // wx[box]
        key = cx * self._n[1] + cy
        order = np.argsort(key, kind="stable")
        self._pair_box = box[order]
        sorted_key = key[order]
        ncells = int(self._n[0] * self._n[1])
        self._cell_start = np.searchsorted(sorted_key, np.arange(ncells), side="left")
        self._cell_count = np.searchsorted(sorted_key, np.arange(ncells), side="right") - self._cell_start

    def surface_height(self, xy, z_top: float = 50.0) -> np.ndarray:
        """See ``surface_height``; ``xy`` is (..., 2), the result has shape (...)."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.shape[-1] != 2:
            raise ValueError(f"surface_height: xy must have shape (..., 2), got {xy.shape}")
        shape = xy.shape[:-1]
        q = xy.reshape(-1, 2)
        out = np.zeros(q.shape[0], dtype=np.float64)
        if self.num_boxes == 0 or q.shape[0] == 0:
            return out.reshape(shape)
        rel = (q - self._origin) / self._cell
        with np.errstate(invalid="ignore"):
            ci = np.floor(rel)
        valid = np.isfinite(ci).all(axis=1) & (ci >= 0).all(axis=1) & (ci < self._n).all(axis=1)
        ci = np.where(valid[:, None], ci, 0).astype(np.int64)
        key = ci[:, 0] * self._n[1] + ci[:, 1]
        cnt = np.where(valid, self._cell_count[key], 0)
        todo = np.flatnonzero(cnt > 0)
        if todo.size == 0:
            return out.reshape(shape)
        # Process the queries that have candidates in chunks of at most ~_PAIRS_PER_CHUNK pairs.
        csum = np.cumsum(cnt[todo])
        start = 0
        while start < todo.size:
            base = csum[start - 1] if start else 0
            stop = max(int(np.searchsorted(csum, base + _PAIRS_PER_CHUNK, side="right")), start + 1)
            qi = todo[start:stop]
            c = cnt[qi]
            seg = np.cumsum(c) - c
            pq = np.repeat(np.arange(qi.size), c)
            off = np.arange(int(c.sum()), dtype=np.int64) - np.repeat(seg, c)
            b = self._pair_box[np.repeat(self._cell_start[key[qi]], c) + off]
            z = self._hit_z(q[qi][pq], b, float(z_top))
            out[qi] = np.maximum(np.maximum.reduceat(z, seg), 0.0)
            start = stop
        return out.reshape(shape)

    def _hit_z(self, xy: np.ndarray, b: np.ndarray, z_top: float) -> np.ndarray:
        """z of the first crossing of box ``b[p]``'s surface by the ray down from (xy[p], z_top);
        -inf where the ray misses the box.

        The vertical line is parametrised from the box centre's height, z = c_z - t, so the hit
        heights are exact to the rounding of the box's own size (not of z_top)."""
        rt = self._rt[b]  # (P, 3, 3)
        ol = np.einsum("pij,pj->pi", rt[:, :, :2], xy - self._center[b, :2])  # R^T (x - c_x, y - c_y, 0)
        dl = -rt[:, :, 2]  # R^T (0, 0, -1)
        h = self._half[b]
        parallel = np.abs(dl) < 1e-12
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / np.where(parallel, 1.0, dl)
            t1 = (-h - ol) * inv
            t2 = (h - ol) * inv
        tmin = np.minimum(t1, t2)
        tmax = np.maximum(t1, t2)
        inside = np.abs(ol) <= h
        tmin = np.where(parallel, np.where(inside, -np.inf, np.inf), tmin)
        tmax = np.where(parallel, np.where(inside, np.inf, -np.inf), tmax)
        t_near = tmin.max(axis=1)
        t_far = tmax.min(axis=1)
        cz = self._center[b, 2]
        z_in = cz - t_near  # where the line enters the box (its upper surface)
        z_out = cz - t_far  # where it leaves it
        line_hits = t_near <= t_far
        # A ray that starts inside a box first crosses its surface on the way out (as a mesh ray
        # cast would); a box entirely above the ray's origin is not hit.
        z = np.where(z_in <= z_top, z_in, np.where(z_out <= z_top, z_out, -np.inf))
        return np.where(line_hits, z, -np.inf)


def surface_height(boxes: BoxSet, xy, z_top: float = 50.0) -> np.ndarray:
    """Exact terrain height under each query point.

    For each ``xy[..., :]`` = (x, y): the z of the first box surface hit by a ray cast straight down
    from (x, y, z_top), and 0.0 (the ground plane) where the ray meets no box above z = 0. A ray that
    starts inside a box reports that box's exit face, like a ray cast against ``to_trimesh()``. Exact
    up to float64 rounding (slab method on each oriented box). Returns an array of shape ``xy.shape[:-1]``.

    Builds a ``BoxRaycaster`` each call; keep one for repeated queries against the same boxes."""
    return BoxRaycaster(boxes).surface_height(xy, z_top)
