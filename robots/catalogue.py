"""The object catalogue: everyday-like objects with procedural textures.

Each object is a few primitive collision shapes with a textured visual mesh whose UV atlas
gives every face its own region of the texture (so that no two faces repeat keypoints). The
textures are drawn from the object's name (deterministic): smoothed noise in lightness and
saturation at three scales with polygons, strokes and letters on top, all in one hue family,
which gives distinctive SIFT key points at several scales while the object keeps one dominant
colour, like most real household objects.

Sizes follow the paper's everyday objects (Sec. IV-A, Fig. 8): the smallest dimension of most
objects is about the 6 cm part radius. The catalogue holds an articulated object (the jointed
"train", three wagons on hinges: one object) and a flexible one (the "caterpillar", a soft
bundle of segments on springy joints).
"""

from __future__ import annotations

import colorsys
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import cv2
import numpy as np

Kind = Literal["box", "cylinder", "sphere", "train", "chain"]


@dataclass(frozen=True)
class ObjectSpec:
    """One catalogue object.

    Attributes:
        name: unique name.
        kind: the shape family. "train" and "chain" are several links in a row.
        size: box (sx, sy, sz) full extents; cylinder (radius, height); sphere (radius,);
            train/chain: one link's box (sx, sy, sz), metres.
        mass: kilograms (per link for train/chain).
        hue: dominant hue of the texture, 0..1.
        links: number of links (train/chain).
        friction: lateral friction coefficient.
        rolling_friction: rolling and spinning friction (bullet's coefficients). A melon is
            no perfect ball: with the default a 6 cm push sent it rolling 20 cm on, across the
            cluster; at 0.01 it rolls on about 5 cm after the rod stops.
    """

    name: str
    kind: Kind
    size: tuple[float, ...]
    mass: float
    hue: float
    links: int = 1
    friction: float = 0.6
    rolling_friction: float = 0.002

    @property
    def footprint(self) -> tuple[float, float]:
        """(length, width) on the table in metres (x along the object's own axis)."""
        if self.kind == "box":
            return self.size[0], self.size[1]
        if self.kind in ("cylinder", "sphere"):
            return 2 * self.size[0], 2 * self.size[0]
        gap = 0.012
        return self.links * self.size[0] + (self.links - 1) * gap, self.size[1]

    @property
    def height(self) -> float:
        """Height when resting on the table, metres."""
        if self.kind == "cylinder":
            return self.size[1]
        if self.kind == "sphere":
            return 2 * self.size[0]
        return self.size[2]


#: The catalogue. Heights differ by >= 1 cm so that touching tops are separated by a visible
#: side face; hues are spread around the colour wheel.
CATALOGUE: tuple[ObjectSpec, ...] = (
    ObjectSpec("cereal_box", "box", (0.15, 0.07, 0.17), 0.35, 0.00),
    ObjectSpec("tea_tin", "cylinder", (0.045, 0.13), 0.30, 0.08),
    ObjectSpec("book", "box", (0.20, 0.14, 0.045), 0.45, 0.16),
    ObjectSpec("shoe_box", "box", (0.22, 0.12, 0.09), 0.40, 0.24),
    ObjectSpec("mug", "cylinder", (0.045, 0.10), 0.30, 0.32),
    ObjectSpec("melon", "sphere", (0.06,), 0.40, 0.40, rolling_friction=0.01),
    ObjectSpec("soup_can", "cylinder", (0.037, 0.115), 0.35, 0.48),
    ObjectSpec("toy_block", "box", (0.10, 0.10, 0.105), 0.25, 0.56),
    ObjectSpec("tissue_box", "box", (0.24, 0.12, 0.075), 0.20, 0.63),
    ObjectSpec("sponge", "box", (0.11, 0.075, 0.055), 0.08, 0.70),
    ObjectSpec("train", "train", (0.10, 0.07, 0.065), 0.15, 0.77, links=3),
    ObjectSpec("caterpillar", "chain", (0.06, 0.07, 0.06), 0.06, 0.85, links=4, friction=0.8),
    ObjectSpec("jam_jar", "cylinder", (0.042, 0.085), 0.35, 0.92),
    ObjectSpec("butter_tub", "box", (0.13, 0.09, 0.065), 0.20, 0.12),
)


def spec(name: str) -> ObjectSpec:
    """The catalogue entry with this name; ValueError if there is none."""
    for s in CATALOGUE:
        if s.name == name:
            return s
    raise ValueError(f"unknown object {name!r}; known: {', '.join(s.name for s in CATALOGUE)}")


def texture(obj: ObjectSpec, size: int = 512, link: int = 0) -> np.ndarray:
    """(size, size, 3) uint8 RGB texture of the object, deterministic in its name (and, for
    the links of a train or chain, in the link's index: link 0 is the object's own).

    Lightness and saturation follow smoothed random noise at three scales (no two places
    alike, like print on packaging), with shapes and letters on top for corners; the hue
    stays in the object's family. Repeated identical elements would make SIFT descriptors
    ambiguous, so every element differs in size, shade and angle. For the same reason every
    link of a train or chain has its own print: with one texture on all, a part's key points
    match the next wagon's just as well, and its fit jumps by one wagon's length."""
    key = obj.name if link == 0 else f"{obj.name}#{link}"
    rng = np.random.default_rng(zlib.crc32(key.encode()))

    def noise(cells: int) -> np.ndarray:
        g = rng.standard_normal((cells, cells)).astype(np.float32)
        return cv2.resize(g, (size, size), interpolation=cv2.INTER_CUBIC)

    field_v = 0.6 * noise(8) + 0.5 * noise(20) + 0.4 * noise(48)
    # a steep curve turns the noise into blobs with clear edges, which SIFT finds well
    field_v = 0.5 + 0.5 * np.tanh(2.5 * field_v / (field_v.std() + 1e-9))
    field_s = noise(10)
    field_s = (field_s - field_s.min()) / (np.ptp(field_s) + 1e-9)
    hue = (obj.hue + 0.012 * noise(8)) % 1.0
    hsv = np.stack([hue * 180.0, (0.55 + 0.4 * field_s) * 255.0,
                    (0.18 + 0.77 * field_v) * 255.0], axis=-1)
    img = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)

    def colour(light: float) -> tuple[int, int, int]:
        h = (obj.hue + rng.normal(0, 0.012)) % 1.0
        sat = float(np.clip(rng.uniform(0.55, 0.95), 0, 1))
        r, g, b = colorsys.hsv_to_rgb(h, sat, float(np.clip(light, 0.15, 1.0)))
        return int(255 * r), int(255 * g), int(255 * b)

    for _ in range(60):
        c = colour(float(rng.choice([0.18, 0.3, 0.85, 1.0])))
        x, y = (int(v) for v in rng.integers(0, size, 2))
        sz = int(rng.integers(10, 48))
        k = rng.integers(0, 3)
        if k == 0:
            n = int(rng.integers(3, 7))
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            rad = sz * rng.uniform(0.4, 1.0, n)
            pts = np.c_[x + rad * np.cos(ang), y + rad * np.sin(ang)].astype(np.int32)
            cv2.fillPoly(img, [pts], c, lineType=cv2.LINE_AA)
        elif k == 1:
            cv2.line(img, (x, y), (x + int(rng.integers(-60, 60)), y + int(rng.integers(-60, 60))),
                     c, int(rng.integers(2, 7)), lineType=cv2.LINE_AA)
        else:
            ch = chr(int(rng.integers(65, 91)))
            cv2.putText(img, ch, (x, y), cv2.FONT_HERSHEY_SIMPLEX, sz / 16.0, c,
                        max(2, sz // 8), lineType=cv2.LINE_AA)
    return img


# ---- visual meshes with atlas UVs -------------------------------------------------------


def _write_obj(path: Path, v: np.ndarray, vt: np.ndarray, vn: np.ndarray, f: list) -> None:
    lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in vt]
    lines += [f"vn {a:.6f} {b:.6f} {c:.6f}" for a, b, c in vn]
    for tri in f:
        lines.append("f " + " ".join(f"{i + 1}/{i + 1}/{i + 1}" for i in tri))
    path.write_text("\n".join(lines) + "\n", encoding="ascii")


def _box_mesh(sx: float, sy: float, sz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, list]:
    hx, hy, hz = sx / 2, sy / 2, sz / 2
    # Each face: (normal, u axis, v axis); the atlas is a 3 x 2 grid of cells.
    faces = [
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)), ((0, 0, -1), (1, 0, 0), (0, -1, 0)),
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)), ((-1, 0, 0), (0, -1, 0), (0, 0, 1)),
        ((0, 1, 0), (-1, 0, 0), (0, 0, 1)), ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ]
    half = np.array([hx, hy, hz])
    V, T, N, F = [], [], [], []
    for k, (n, u, w) in enumerate(faces):
        n, u, w = (np.array(a, float) for a in (n, u, w))
        cu, cv = (k % 3) / 3.0, (k // 3) / 2.0
        for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            V.append(n * half + a * u * half + b * w * half)
            T.append((cu + (a + 1) / 2 * (1 / 3) * 0.96 + 0.006, cv + (b + 1) / 2 * 0.5 * 0.96 + 0.01))
            N.append(n)
        i = 4 * k
        F += [(i, i + 1, i + 2), (i, i + 2, i + 3)]
    return np.array(V), np.array(T), np.array(N), F


def _cylinder_mesh(r: float, h: float, seg: int = 36) -> tuple:
    V, T, N, F = [], [], [], []
    for i in range(seg + 1):
        a = 2 * np.pi * i / seg
        c, s = np.cos(a), np.sin(a)
        for z, v in ((-h / 2, 0.0), (h / 2, 0.66)):
            V.append((r * c, r * s, z))
            T.append((i / seg, v))
            N.append((c, s, 0))
    for i in range(seg):
        a, b, c_, d = 2 * i, 2 * i + 1, 2 * i + 2, 2 * i + 3
        F += [(a, c_, d), (a, d, b)]
    for z, nz, cu in ((h / 2, 1, 0.25), (-h / 2, -1, 0.75)):
        base = len(V)
        V.append((0, 0, z))
        T.append((cu, 0.83))
        N.append((0, 0, nz))
        for i in range(seg + 1):
            a = 2 * np.pi * i / seg
            V.append((r * np.cos(a), r * np.sin(a), z))
            T.append((cu + 0.16 * np.cos(a), 0.83 + 0.16 * np.sin(a)))
            N.append((0, 0, nz))
        for i in range(seg):
            tri = (base, base + 1 + i, base + 2 + i)
            F.append(tri if nz > 0 else (tri[0], tri[2], tri[1]))
    return np.array(V), np.array(T), np.array(N), F


def _sphere_mesh(r: float, n_lat: int = 18, n_lon: int = 32) -> tuple:
    V, T, N, F = [], [], [], []
    for i in range(n_lat + 1):
        th = np.pi * i / n_lat
        for j in range(n_lon + 1):
            ph = 2 * np.pi * j / n_lon
            n = np.array([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)])
            V.append(r * n)
            N.append(n)
            T.append((j / n_lon, 1 - i / n_lat))
    w = n_lon + 1
    for i in range(n_lat):
        for j in range(n_lon):
            a, b = i * w + j, i * w + j + 1
            c, d = a + w, b + w
            F += [(a, c, b), (b, c, d)]
    return np.array(V), np.array(T), np.array(N), F


def link_size(obj: ObjectSpec) -> tuple[float, ...]:
    """Shape parameters of one link (the whole object for single-link kinds)."""
    return obj.size


def write_assets(obj: ObjectSpec, folder: Path) -> tuple[Path, list[Path]]:
    """Write the object's visual mesh (OBJ, one link) and its textures (PNG, one per link)
    into `folder`.

    Returns (mesh path, texture paths). The mesh is centred on the link's origin.
    """
    folder.mkdir(parents=True, exist_ok=True)
    mesh_path = folder / f"{obj.name}.obj"
    n_links = obj.links if obj.kind in ("train", "chain") else 1
    tex_paths = [folder / (f"{obj.name}.png" if k == 0 else f"{obj.name}_{k}.png")
                 for k in range(n_links)]
    if obj.kind in ("box", "train", "chain"):
        mesh = _box_mesh(*obj.size[:3])
    elif obj.kind == "cylinder":
        mesh = _cylinder_mesh(obj.size[0], obj.size[1])
    else:
        mesh = _sphere_mesh(obj.size[0])
    _write_obj(mesh_path, *mesh)
    for k, tex_path in enumerate(tex_paths):
        cv2.imwrite(str(tex_path), cv2.cvtColor(texture(obj, link=k), cv2.COLOR_RGB2BGR))
    return mesh_path, tex_paths
