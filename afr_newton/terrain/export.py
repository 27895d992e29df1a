"""Writing a terrain grid out: the mesh (via trimesh) and a top-down overview image."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import numpy as np

__all__ = ["export_grid", "overview_png", "height_image", "write_png", "MESH_FORMATS"]

MESH_FORMATS = ("obj", "ply", "stl", "glb", "off", "usda", "usd")  # trimesh writes the first five; USD needs usd-core
OVERVIEW_MAX_PIXELS = 40_000_000  # our choice: beyond this choose a coarser resolution


def export_grid(grid, out_dir, formats=("obj", "ply"), *, basename: str = "terrain",
                with_ground: bool = False) -> list[Path]:
    """Write ``grid.mesh(with_ground)`` to ``out_dir/<basename>.<format>`` for each format (see
    ``MESH_FORMATS``). Creates ``out_dir``. Returns the written paths in the order of ``formats``."""
    formats = (formats,) if isinstance(formats, str) else tuple(formats)
    bad = [f for f in formats if f not in MESH_FORMATS]
    if bad or not formats:
        raise ValueError(f"export_grid: unsupported mesh format(s) {bad or formats!r}; "
                         f"choose from {', '.join(MESH_FORMATS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    mesh = grid.mesh(with_ground=with_ground)
    if len(mesh.faces) == 0:
        raise ValueError("export_grid: the grid has no boxes (flat ground only); pass with_ground=True to "
                         "write the ground quad")
    paths = []
    for fmt in formats:
        path = out / f"{basename}.{fmt}"
        if fmt in ("usd", "usda"):
            write_usd_mesh(mesh, path)
        else:
            mesh.export(str(path), file_type=fmt)
        paths.append(path)
    return paths


def write_usd_mesh(mesh, path, *, prim_path: str = "/Terrain") -> Path:
    """Write a trimesh as a USD stage (Z up, metres) with one UsdGeom.Mesh (imports usd-core lazily)."""
    from pxr import Gf, Usd, UsdGeom, Vt

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    geom = UsdGeom.Mesh.Define(stage, prim_path)
    geom.CreatePointsAttr(Vt.Vec3fArray([Gf.Vec3f(*map(float, v)) for v in np.asarray(mesh.vertices)]))
    faces = np.asarray(mesh.faces, dtype=np.int64)
    geom.CreateFaceVertexCountsAttr(Vt.IntArray([3] * len(faces)))
    geom.CreateFaceVertexIndicesAttr(Vt.IntArray([int(i) for i in faces.ravel()]))
    geom.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)  # counter-clockwise seen from outside
    stage.SetDefaultPrim(geom.GetPrim())
    stage.GetRootLayer().Save()
    return Path(path)


def height_image(grid, resolution: float = 0.025) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """(H, W) exact surface heights of ``grid`` sampled at pixel centres ``resolution`` [m] apart, image
    row 0 at the largest y (top-down view, x to the right, y up), and the image's (x0, x1, y0, y1)."""
    if not resolution > 0.0:
        raise ValueError(f"resolution must be > 0 m, got {resolution!r}")
    x0, y0, x1, y1 = grid.extent
    w = max(1, int(round((x1 - x0) / resolution)))
    h = max(1, int(round((y1 - y0) / resolution)))
    if w * h > OVERVIEW_MAX_PIXELS:
        raise ValueError(f"overview of {w} x {h} pixels is too large; use a coarser resolution than {resolution} m")
    xs = x0 + (np.arange(w) + 0.5) * (x1 - x0) / w
    ys = y1 - (np.arange(h) + 0.5) * (y1 - y0) / h
    gx, gy = np.meshgrid(xs, ys)
    z = grid.surface_height(np.stack([gx, gy], axis=-1))
    return z, (x0, x1, y0, y1)


# A small terrain-like colour ramp (height 0 -> 1 of the image's range): blue-grey, green, tan, white.
_RAMP = np.array([[0.20, 0.24, 0.35], [0.25, 0.55, 0.35], [0.80, 0.75, 0.45], [0.60, 0.40, 0.25], [0.98, 0.98, 0.98]])


def _colorize(z: np.ndarray) -> np.ndarray:
    zmax = float(z.max()) if z.size else 0.0
    u = z / zmax if zmax > 0 else np.zeros_like(z)
    pos = u * (len(_RAMP) - 1)
    i = np.clip(np.floor(pos).astype(int), 0, len(_RAMP) - 2)
    f = (pos - i)[..., None]
    rgb = _RAMP[i] * (1.0 - f) + _RAMP[i + 1] * f
    return (np.clip(rgb, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def write_png(path, rgb: np.ndarray) -> Path:
    """Write an (H, W, 3) uint8 image as an 8-bit RGB PNG with zlib + struct only."""
    rgb = np.ascontiguousarray(rgb, dtype=np.uint8)
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"write_png: expected an (H, W, 3) image, got {rgb.shape}")
    h, w, _ = rgb.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), rgb.reshape(h, w * 3)], axis=1).tobytes()  # filter 0

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    path = Path(path)
    path.write_bytes(png)
    return path


def _tile_label(grid, level: int, col: int) -> str:
    return f"{grid.types[col]}\nL{level} d={grid.difficulties[level]:.2f}"


def overview_png(grid, path, resolution: float = 0.025, *, use_matplotlib: bool | None = None) -> list[Path]:
    """A top-down height image of ``grid`` (exact ``surface_height`` on a ``resolution`` grid, x to the
    right = difficulty, y up = terrain type) with each tile's type name and level on it.

    Uses matplotlib when importable (``use_matplotlib=None``) or asked for (``True``); otherwise writes a
    plain PNG (zlib + struct, thin black tile borders, no text) and a sidecar ``<path>.txt`` legend
    listing each tile's pixel box, type, level and features. Returns the written paths."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    z, (x0, x1, y0, y1) = height_image(grid, resolution)
    plt = None
    if use_matplotlib is not False:
        try:
            import matplotlib

            matplotlib.use("Agg")
            import matplotlib.pyplot as plt
        except ImportError:
            if use_matplotlib:
                raise
            plt = None
    t = grid.tile_size
    if plt is not None:
        h, w = z.shape
        fig_w = min(30.0, max(6.0, w / 100.0))
        fig, ax = plt.subplots(figsize=(fig_w, fig_w * h / w + 0.8))
        im = ax.imshow(z, extent=(x0, x1, y0, y1), origin="upper", cmap="terrain", interpolation="nearest")
        fig.colorbar(im, ax=ax, label="surface height [m]", shrink=0.8)
        for i in range(grid.num_levels):
            for j in range(grid.num_types):
                ox, oy = grid.origins[i, j, :2]
                ax.text(ox, oy + 0.35 * t, _tile_label(grid, i, j), ha="center", va="top", fontsize=6,
                        color="black", bbox=dict(boxstyle="round,pad=0.2", fc="white", alpha=0.7, lw=0))
        ax.set_xticks(np.arange(grid.num_levels + 1) * t)
        ax.set_yticks(np.arange(grid.num_types + 1) * t)
        ax.grid(True, color="k", lw=0.4)
        ax.set_xlabel("x [m] (difficulty level ->)")
        ax.set_ylabel("y [m] (terrain type)")
        fig.tight_layout()
        fig.savefig(path, dpi=150)
        plt.close(fig)
        return [path]
    rgb = _colorize(z)
    h, w = z.shape
    px = (np.arange(grid.num_levels + 1) * t - x0) / (x1 - x0) * w
    py = (y1 - np.arange(grid.num_types + 1) * t) / (y1 - y0) * h
    for c in np.clip(np.round(px).astype(int), 0, w - 1):
        rgb[:, c] = 0
    for r in np.clip(np.round(py).astype(int), 0, h - 1):
        rgb[r, :] = 0
    write_png(path, rgb)
    legend = path.with_name(path.name + ".txt")
    lines = [f"{path.name}: {w} x {h} pixels, {resolution} m per pixel, x to the right, y up (row 0 is "
             f"y = {y1:g} m); colour = surface height 0 .. {float(z.max()):.3f} m "
             "(blue-grey, green, tan, brown, white); black lines are tile borders.",
             "level  type                 d     columns      rows         features"]
    for i in range(grid.num_levels):
        for j in range(grid.num_types):
            c0, c1 = int(round(px[i])), int(round(px[i + 1])) - 1
            r0, r1 = int(round(py[j + 1])), int(round(py[j])) - 1
            feats = ", ".join(f"{k}={v:.3g}" for k, v in grid.features[i][j].items())
            lines.append(f"{i:5d}  {grid.types[j]:<20s} {grid.difficulties[i]:.2f}  {c0:5d}-{c1:<5d}  "
                         f"{r0:5d}-{r1:<5d}  {feats}")
    legend.write_text("\n".join(lines) + "\n")
    return [path, legend]
