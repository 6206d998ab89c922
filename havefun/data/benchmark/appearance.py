"""Procedural identities for the FS-Anny benchmarks: UV textures and off-template geometry.

An identity is a small dataclass of sampled choices (skin tone, garments and their patterns, hair,
face details for bodies; skin, moles, scars, nail polish, palm lines for hands). It is painted into
a UV texture of the Anny mesh by rasterising the mesh's UV layout with the project's rasterizer:
every texel gets its canonical 3D position, normal and soft body-region memberships, and the
patterns are functions of the 3D position, so they are continuous across UV seams.

Region memberships come from the skinning weights summed over bone groups (e.g. ``torso`` = the
spine, clavicle and shoulder bones), a soft and topology-independent body-part segmentation.

Body identities also get geometry the template cannot represent: per-vertex offsets along the
canonical normals for loose tops, flared skirts and hair volume, so a fixed-topology template
baseline is at a disadvantage, as with real people.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Optional

import numpy as np
import torch

from havefun.render import interpolate, rasterize
from havefun.render.mesh_renderer import vertex_normals

__all__ = [
    "Garment",
    "BodyIdentity",
    "HandIdentity",
    "sample_body_identity",
    "sample_hand_identity",
    "region_weights",
    "texel_attributes",
    "paint_body_texture",
    "paint_hand_texture",
    "body_offsets",
    "dilate_texture",
]

# Skin tones (linear-ish sRGB in [0, 1]), light to dark, loosely after the Fitzpatrick scale.
SKIN_TONES = np.array(
    [
        [0.96, 0.80, 0.69],
        [0.92, 0.74, 0.60],
        [0.85, 0.64, 0.50],
        [0.76, 0.55, 0.40],
        [0.62, 0.43, 0.30],
        [0.47, 0.31, 0.21],
        [0.33, 0.22, 0.15],
    ]
)
HAIR_COLORS = np.array(
    [[0.05, 0.04, 0.03], [0.18, 0.11, 0.06], [0.35, 0.22, 0.12], [0.72, 0.58, 0.35], [0.55, 0.23, 0.10], [0.62, 0.62, 0.60]]
)
PATTERNS = ("solid", "stripes", "checks", "dots")

# Bone groups by reference (Anny) bone names (``model.reference_names()``; names from
# havefun.body); a bone belongs to the first group whose prefix list matches it. SMPL-X's jaw has no
# Anny counterpart and keeps its own name.
BODY_GROUPS: dict[str, tuple[str, ...]] = {
    "head": ("head", "eye.", "jaw"),
    "neck": ("neck",),
    "hand": ("wrist", "finger", "metacarpal"),
    "lowerarm": ("lowerarm",),
    "upperarm": ("upperarm",),
    "torso": ("spine", "clavicle", "shoulder"),
    "foot": ("foot", "toe"),
    "lowerleg": ("lowerleg",),
    "upperleg": ("upperleg",),
    "hips": ("root", "pelvis"),
}


@dataclass
class Garment:
    """One piece of clothing: ``kind`` picks the regions it covers, the rest its look."""

    kind: str
    color: tuple[float, float, float]
    color2: tuple[float, float, float]
    pattern: str = "solid"
    scale: float = 0.05  # pattern period in metres
    angle: float = 0.0  # stripe direction (radians, in the body's frontal plane)
    looseness: float = 0.0  # offset along the normal in metres (loose clothing)


@dataclass
class BodyIdentity:
    seed: int
    shape: list[float]
    skin: tuple[float, float, float]
    top: Garment
    bottom: Garment
    shoes: tuple[float, float, float]
    hair_color: tuple[float, float, float]
    hair_style: str  # "short" | "long" | "bun" | "buzz"
    hair_volume: float  # metres
    lips: tuple[float, float, float]
    iris: tuple[float, float, float]

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class HandIdentity:
    seed: int
    shape: list[float]
    skin: tuple[float, float, float]
    palm_lighten: float
    moles: list[tuple[float, float, float, float]] = field(default_factory=list)  # (x, y, z, radius) canonical
    scars: list[tuple[float, float, float, float, float, float, float]] = field(default_factory=list)  # p0, p1, width
    nail_polish: Optional[tuple[float, float, float]] = None
    palm_line_strength: float = 0.5

    def to_dict(self) -> dict:
        return asdict(self)


def _color(rng: np.random.Generator, saturated: bool = True) -> tuple[float, float, float]:
    h = rng.uniform(0, 1)
    s = rng.uniform(0.35, 0.9) if saturated else rng.uniform(0.0, 0.25)
    v = rng.uniform(0.25, 0.95)
    i = int(h * 6) % 6
    f = h * 6 - int(h * 6)
    p, q, t = v * (1 - s), v * (1 - f * s), v * (1 - (1 - f) * s)
    rgb = [(v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q)][i]
    return tuple(float(c) for c in rgb)


def _skin(rng: np.random.Generator) -> tuple[float, float, float]:
    x = rng.uniform(0, len(SKIN_TONES) - 1)
    i = int(x)
    j = min(i + 1, len(SKIN_TONES) - 1)
    c = SKIN_TONES[i] * (1 - (x - i)) + SKIN_TONES[j] * (x - i)
    c = c * rng.uniform(0.95, 1.05, size=3)
    return tuple(float(v) for v in np.clip(c, 0, 1))


def sample_body_identity(seed: int, num_shape: int) -> BodyIdentity:
    """A random body identity, deterministic in ``seed``."""
    rng = np.random.default_rng([seed, 0xB0D1])
    shape = np.clip(rng.normal(0.5, 0.18, size=num_shape), 0.05, 0.95)
    top = Garment(
        kind=str(rng.choice(["tshirt", "longsleeve", "tank"], p=[0.45, 0.35, 0.2])),
        color=_color(rng),
        color2=_color(rng, saturated=bool(rng.uniform() < 0.5)),
        pattern=str(rng.choice(PATTERNS, p=[0.3, 0.3, 0.2, 0.2])),
        scale=float(rng.uniform(0.03, 0.09)),
        angle=float(rng.choice([0.0, math.pi / 2, math.pi / 4]) + rng.normal(0, 0.05)),
        looseness=float(rng.uniform(0.004, 0.02)),
    )
    bottom = Garment(
        kind=str(rng.choice(["pants", "shorts", "skirt"], p=[0.5, 0.25, 0.25])),
        color=_color(rng, saturated=bool(rng.uniform() < 0.6)),
        color2=_color(rng),
        pattern=str(rng.choice(PATTERNS, p=[0.55, 0.15, 0.2, 0.1])),
        scale=float(rng.uniform(0.03, 0.08)),
        angle=float(rng.choice([0.0, math.pi / 2])),
        looseness=float(rng.uniform(0.004, 0.015)),
    )
    return BodyIdentity(
        seed=int(seed),
        shape=[float(s) for s in shape],
        skin=_skin(rng),
        top=top,
        bottom=bottom,
        shoes=_color(rng, saturated=bool(rng.uniform() < 0.4)),
        hair_color=tuple(float(c) for c in HAIR_COLORS[rng.integers(len(HAIR_COLORS))] * rng.uniform(0.85, 1.15)),
        hair_style=str(rng.choice(["short", "long", "bun", "buzz"], p=[0.4, 0.3, 0.15, 0.15])),
        hair_volume=float(rng.uniform(0.01, 0.035)),
        lips=tuple(float(c) for c in np.clip(np.array(_skin(rng)) * np.array([0.85, 0.55, 0.55]), 0, 1)),
        iris=tuple(float(c) for c in [(0.25, 0.15, 0.08), (0.2, 0.35, 0.55), (0.3, 0.4, 0.2), (0.1, 0.07, 0.05)][rng.integers(4)]),
    )


def sample_hand_identity(seed: int, num_shape: int, canonical_verts: torch.Tensor, dorsal: torch.Tensor) -> HandIdentity:
    """A random hand identity, deterministic in ``seed``.

    Moles and scars are placed on the back of the hand (``dorsal [V]`` bool over the canonical
    vertices ``canonical_verts [V, 3]``).
    """
    rng = np.random.default_rng([seed, 0x4A2D])
    shape = np.clip(rng.normal(0.5, 0.18, size=num_shape), 0.05, 0.95)
    verts = canonical_verts.detach().cpu().numpy()
    back = np.flatnonzero(dorsal.cpu().numpy())
    moles = []
    for _ in range(int(rng.integers(0, 5))):
        p = verts[back[rng.integers(len(back))]]
        moles.append((float(p[0]), float(p[1]), float(p[2]), float(rng.uniform(0.0015, 0.004))))
    scars = []
    for _ in range(int(rng.integers(0, 3))):
        p0 = verts[back[rng.integers(len(back))]]
        d = rng.normal(size=3)
        d = d / np.linalg.norm(d) * rng.uniform(0.01, 0.03)
        scars.append(tuple(float(x) for x in (*p0, *(p0 + d), rng.uniform(0.0008, 0.0018))))
    polish = _color(rng) if rng.uniform() < 0.4 else None
    return HandIdentity(
        seed=int(seed),
        shape=[float(s) for s in shape],
        skin=_skin(rng),
        palm_lighten=float(rng.uniform(0.05, 0.2)),
        moles=moles,
        scars=scars,
        nail_polish=polish,
        palm_line_strength=float(rng.uniform(0.3, 0.8)),
    )


# ------------------------------------------------------------------------------------ geometry helpers
def region_weights(joint_names: list[str], skin_weights: torch.Tensor, groups: dict[str, tuple[str, ...]] = BODY_GROUPS) -> dict[str, torch.Tensor]:
    """Soft per-vertex memberships ``{group: [V]}`` = skinning weights summed over each bone group."""
    out = {g: torch.zeros(skin_weights.shape[0], dtype=skin_weights.dtype, device=skin_weights.device) for g in groups}
    for b, name in enumerate(joint_names):
        for g, prefixes in groups.items():
            if any(name.startswith(p) for p in prefixes):
                out[g] = out[g] + skin_weights[:, b]
                break
    return out


def texel_attributes(
    uv: torch.Tensor, face_uv: torch.Tensor, faces: torch.Tensor, vertex_attrs: torch.Tensor, resolution: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rasterise the UV layout: per-texel interpolated vertex attributes and coverage.

    Args:
        uv: float [T, 2] texture coordinates (v = 0 at the bottom row); face_uv, faces: int [F, 3].
        vertex_attrs: float [V, C] per-vertex attributes (e.g. canonical position, normal, regions).
        resolution: texture size R (square).
    Returns:
        ``(attrs [R, R, C], covered [R, R] bool)``, row 0 = the top of the texture image.
    """

    # texture row r is at v = 1 - (r + 0.5)/R; NDC y = 2 (1 - v) - 1 puts row 0 at the top.
    pos = torch.stack([uv[:, 0] * 2 - 1, (1 - uv[:, 1]) * 2 - 1, torch.zeros_like(uv[:, 0]), torch.ones_like(uv[:, 0])], -1)
    rast = rasterize(pos[None].float().contiguous(), face_uv.to(torch.int32).contiguous(), (resolution, resolution))
    # barycentrics index the UV triangle's corners; the same corners in `faces` carry the vertex attributes
    attrs = interpolate(vertex_attrs.float()[None].contiguous(), rast, faces.to(torch.int32).contiguous())[0]
    return attrs, rast[0, ..., 3] > 0


def dilate_texture(texture: np.ndarray, covered: np.ndarray, iterations: int = 8) -> np.ndarray:
    """Grow the painted texels into the empty ones (so bilinear lookups near seams stay clean)."""
    import cv2

    tex = texture.copy()
    cov = covered.astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    for _ in range(iterations):
        grown = cv2.dilate(cov, kernel)
        ring = (grown > 0) & (cov == 0)
        if not ring.any():
            break
        acc = cv2.blur(tex * cov[..., None], (3, 3))
        n = cv2.blur(cov.astype(np.float32), (3, 3))
        tex[ring] = acc[ring] / np.maximum(n[ring], 1e-6)[:, None]
        cov = grown
    return tex


def _value_noise(p: torch.Tensor, scale: float, seed: int) -> torch.Tensor:
    """Smooth 3D value noise in [0, 1] at points ``p [..., 3]`` (period ``scale`` metres)."""
    q = p / scale
    i = torch.floor(q)
    f = q - i
    f = f * f * (3 - 2 * f)
    out = torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)

    def h(c):
        n = (c[..., 0] * 73856093 + c[..., 1] * 19349663 + c[..., 2] * 83492791 + seed * 2654435761) % 1000003
        return (torch.sin(n * 12.9898) * 43758.5453).frac().abs()

    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                c = i + torch.tensor([dx, dy, dz], dtype=p.dtype, device=p.device)
                w = (f[..., 0] if dx else 1 - f[..., 0]) * (f[..., 1] if dy else 1 - f[..., 1]) * (f[..., 2] if dz else 1 - f[..., 2])
                out = out + w * h(c)
    return out


def _pattern(p: torch.Tensor, g: Garment, seed: int) -> torch.Tensor:
    """Pattern mix factor in [0, 1] (0 = colour, 1 = colour2) at canonical points ``p [..., 3]``."""
    if g.pattern == "solid":
        return torch.zeros(p.shape[:-1], dtype=p.dtype, device=p.device)
    if g.pattern == "stripes":
        d = p[..., 1] * math.cos(g.angle) + p[..., 0] * math.sin(g.angle)
        s = torch.sin(2 * math.pi * d / g.scale)
        return torch.sigmoid(s * 12.0)
    if g.pattern == "checks":
        c = torch.floor(p / g.scale).sum(-1)
        return torch.remainder(c, 2.0)
    # dots ("print"): jittered lattice of discs
    q = p / g.scale
    cell = torch.floor(q)
    jitter = _value_noise(cell * g.scale * 1.0001 + 0.5 * g.scale, g.scale, seed) * 0.4 - 0.2
    d = (q - cell - 0.5 - jitter[..., None]).norm(dim=-1)
    return (d < 0.28).to(p.dtype)


def _mix(a: torch.Tensor, b, t: torch.Tensor) -> torch.Tensor:
    b = torch.as_tensor(b, dtype=a.dtype, device=a.device)
    return a * (1 - t[..., None]) + b * t[..., None]


def _garment_masks(ident: BodyIdentity, reg: dict[str, torch.Tensor], pos: torch.Tensor, joints: dict[str, torch.Tensor]):
    """Soft coverage of the top, the bottom and the shoes at points with regions ``reg``."""
    top_regions = {"tank": ("torso",), "tshirt": ("torso", "upperarm"), "longsleeve": ("torso", "upperarm", "lowerarm")}[ident.top.kind]
    top = sum(reg[r] for r in top_regions)
    hips_y = joints["root"][1]
    knee_y = 0.5 * (joints["lowerleg01.L"][1] + joints["lowerleg01.R"][1])
    ankle_y = 0.5 * (joints["foot.L"][1] + joints["foot.R"][1])
    y = pos[..., 1]
    if ident.bottom.kind == "pants":
        bottom = reg["hips"] + reg["upperleg"] + reg["lowerleg"] * torch.sigmoid((y - (ankle_y + 0.04)) / 0.005)
    elif ident.bottom.kind == "shorts":
        cut = hips_y - 0.55 * (hips_y - knee_y)
        bottom = (reg["hips"] + reg["upperleg"]) * torch.sigmoid((y - cut) / 0.004)
    else:  # skirt, down to just above the knee
        cut = knee_y + 0.06
        bottom = (reg["hips"] + reg["upperleg"]) * torch.sigmoid((y - cut) / 0.004)
    # the top ends a little above the hips (the waistband of the bottom shows)
    top = top * torch.sigmoid((y - (hips_y + 0.02)) / 0.01)
    shoes = reg["foot"] + reg["lowerleg"] * torch.sigmoid(((ankle_y + 0.03) - y) / 0.004)
    return top.clamp(0, 1), bottom.clamp(0, 1), shoes.clamp(0, 1)


def _hair_mask(ident: BodyIdentity, reg: dict[str, torch.Tensor], pos: torch.Tensor, normal: torch.Tensor, joints):
    """Soft hair coverage on the head (and down the back for long hair)."""
    head = joints["head"]
    eye_y = 0.5 * (joints["eye.L"][1] + joints["eye.R"][1])
    eye_z = 0.5 * (joints["eye.L"][2] + joints["eye.R"][2])
    rel = pos - head
    y, z = pos[..., 1], pos[..., 2]
    on_head = reg["head"] + reg["neck"] * (ident.hair_style == "long")
    above = torch.sigmoid((y - (eye_y + 0.045)) / 0.006)  # the hairline above the brows
    behind = torch.sigmoid(((eye_z - 0.06) - z) / 0.01)  # the back of the head
    if ident.hair_style == "long":
        behind = behind * torch.sigmoid((y - (head[1] - 0.2)) / 0.01)
    elif ident.hair_style == "buzz":
        behind = behind * torch.sigmoid((y - (eye_y - 0.02)) / 0.006)
    else:
        behind = behind * torch.sigmoid((y - (eye_y - 0.05)) / 0.006)
    hair = on_head * torch.maximum(above, behind)
    if ident.hair_style == "bun":
        bun_c = head + torch.tensor([0.0, 0.15, -0.07], dtype=pos.dtype, device=pos.device)
        hair = torch.maximum(hair, reg["head"] * torch.sigmoid((0.08 - (pos - bun_c).norm(dim=-1)) / 0.01))
    return hair.clamp(0, 1), rel


def paint_body_texture(ident: BodyIdentity, model, canonical_verts: torch.Tensor, resolution: int = 1024) -> tuple[np.ndarray, dict]:
    """Paint a body identity into a UV texture ``[R, R, 3]`` float32 in [0, 1].

    ``canonical_verts [V, 3]``: the identity's canonical-pose vertices (its shape applied).
    Returns the texture and a dict of per-vertex soft masks (``top``, ``bottom``, ``hair``) used
    for the geometry offsets.
    """

    faces = model.faces
    reg = region_weights(_reference_names(model), model.skin_weights)
    names = list(reg)
    normals = vertex_normals(canonical_verts, faces)
    attrs = torch.cat([canonical_verts, normals, torch.stack([reg[n] for n in names], -1)], -1)
    tex_attr, covered = texel_attributes(model.uv, model.face_uv, faces, attrs, resolution)
    pos, nrm = tex_attr[..., :3], tex_attr[..., 3:6]
    treg = {n: tex_attr[..., 6 + i] for i, n in enumerate(names)}
    joints = _canonical_joints(model, ident)
    color = torch.as_tensor(ident.skin, dtype=torch.float32).expand(*pos.shape[:-1], 3).clone()
    # skin: low-frequency blotches and a little darker at the extremities
    color = color * (0.94 + 0.1 * _value_noise(pos, 0.08, ident.seed))[..., None]
    # face: lips and irises, brows (simple shapes relative to the eye joints)
    eye_l, eye_r = joints["eye.L"], joints["eye.R"]
    eye_c = 0.5 * (eye_l + eye_r)
    mouth = eye_c + torch.tensor([0.0, -0.075, 0.005])
    lip = torch.exp(-(((pos[..., 0] - mouth[0]) / 0.022) ** 2 + ((pos[..., 1] - mouth[1]) / 0.007) ** 2)) * (nrm[..., 2] > 0.3)
    color = _mix(color, ident.lips, lip.clamp(0, 1) * treg["head"])
    for e in (eye_l, eye_r):
        brow = torch.exp(-(((pos[..., 0] - e[0]) / 0.022) ** 2 + ((pos[..., 1] - (e[1] + 0.028)) / 0.004) ** 2)) * (nrm[..., 2] > 0.2)
        color = _mix(color, ident.hair_color, 0.8 * brow * treg["head"])
        d = (pos - e).norm(dim=-1)
        color = _mix(color, (0.95, 0.95, 0.93), torch.sigmoid((0.0125 - d) / 0.0008) * (pos[..., 2] > e[2]))
        color = _mix(color, ident.iris, torch.sigmoid((0.0065 - (pos[..., :2] - e[:2]).norm(dim=-1)) / 0.0005) * (pos[..., 2] > e[2] + 0.005))
        color = _mix(color, (0.02, 0.02, 0.02), torch.sigmoid((0.0028 - (pos[..., :2] - e[:2]).norm(dim=-1)) / 0.0004) * (pos[..., 2] > e[2] + 0.008))
    hair, _ = _hair_mask(ident, treg, pos, nrm, joints)
    strands = 0.85 + 0.3 * _value_noise(pos * torch.tensor([8.0, 1.0, 8.0]), 0.05, ident.seed + 7)
    color = _mix(color, torch.as_tensor(ident.hair_color) * 1.0, hair) * torch.where(hair[..., None] > 0.5, strands[..., None], torch.ones_like(strands[..., None]))
    top, bottom, shoes = _garment_masks(ident, treg, pos, joints)
    for g, m in ((ident.bottom, bottom), (ident.top, top)):
        t = _pattern(pos, g, ident.seed)
        cloth = _mix(torch.as_tensor(g.color, dtype=torch.float32).expand_as(color), g.color2, t)
        cloth = cloth * (0.92 + 0.12 * _value_noise(pos, 0.02, ident.seed + 3))[..., None]  # fabric texture
        color = color * (1 - m[..., None]) + cloth * m[..., None]
    color = color * (1 - shoes[..., None]) + torch.as_tensor(ident.shoes) * shoes[..., None]
    tex = color.clamp(0, 1).numpy().astype(np.float32)
    tex = dilate_texture(tex, covered.numpy())
    vmask = _vertex_masks(ident, reg, canonical_verts, normals, joints)
    return tex, vmask


def _reference_names(model) -> list[str]:
    return model.reference_names() if hasattr(model, "reference_names") else list(model.joint_names)


def _canonical_joints(model, ident) -> dict[str, torch.Tensor]:
    """Canonical-pose bone heads by own name and by reference (Anny) name."""
    shape = torch.tensor(ident.shape, dtype=torch.float32)[None]
    out = model(model.canonical_pose()[None], shape=shape)
    lookup = model.bone_lookup() if hasattr(model, "bone_lookup") else {n: i for i, n in enumerate(model.joint_names)}
    return {n: out.joints[0, i].detach() for n, i in lookup.items()}


def _vertex_masks(ident, reg, verts, normals, joints) -> dict[str, torch.Tensor]:
    top, bottom, _ = _garment_masks(ident, reg, verts, joints)
    hair, _ = _hair_mask(ident, reg, verts, normals, joints)
    return {"top": top, "bottom": bottom, "hair": hair}


def body_offsets(ident: BodyIdentity, model, canonical_verts: torch.Tensor, vmask: dict[str, torch.Tensor]) -> torch.Tensor:
    """Per-vertex canonical offsets ``[V, 3]`` (metres) for loose clothing, skirts and hair volume."""

    n = vertex_normals(canonical_verts, model.faces)
    joints = _canonical_joints(model, ident)
    off = n * (ident.top.looseness * vmask["top"])[:, None]
    y = canonical_verts[:, 1]
    if ident.bottom.kind == "skirt":
        hips_y = joints["root"][1]
        drop = (hips_y - y).clamp_min(0.0)
        # flare: horizontal push away from the body's vertical axis growing with the drop
        radial = canonical_verts.clone()
        radial[:, 1] = 0.0
        radial[:, 0] = radial[:, 0] - joints["root"][0]
        radial[:, 2] = radial[:, 2] - joints["root"][2]
        radial = radial / radial.norm(dim=-1, keepdim=True).clamp_min(1e-6)
        off = off + radial * (0.25 * drop * vmask["bottom"])[:, None] + n * (ident.bottom.looseness * vmask["bottom"])[:, None]
    else:
        off = off + n * (ident.bottom.looseness * vmask["bottom"])[:, None]
    hair = vmask["hair"]
    vol = ident.hair_volume * (0.4 if ident.hair_style == "buzz" else 1.0)
    off = off + n * (vol * hair)[:, None]
    # smooth the offsets over the mesh (a few uniform-Laplacian passes) so edges of garments stay clean
    f = model.faces
    for _ in range(3):
        acc = torch.zeros_like(off)
        cnt = torch.zeros(off.shape[0], 1)
        for a, b in ((0, 1), (1, 2), (2, 0), (1, 0), (2, 1), (0, 2)):
            acc.index_add_(0, f[:, a], off[f[:, b]])
            cnt.index_add_(0, f[:, a], torch.ones(f.shape[0], 1))
        off = 0.5 * off + 0.5 * acc / cnt.clamp_min(1)
    return off


def paint_hand_texture(ident: HandIdentity, model, canonical_verts: torch.Tensor, dorsal_dir: torch.Tensor, resolution: int = 512) -> np.ndarray:
    """Paint a hand identity into a UV texture ``[R, R, 3]`` float32 in [0, 1].

    ``dorsal_dir [3]``: the direction the back of the canonical hand faces.
    """

    faces = model.faces
    normals = vertex_normals(canonical_verts, faces)
    tips = torch.zeros(canonical_verts.shape[0])
    for b, name in enumerate(_reference_names(model)):
        if name.startswith("finger") and name.split(".")[0].endswith("-3"):
            tips = tips + model.skin_weights[:, b]
    attrs = torch.cat([canonical_verts, normals, tips[:, None]], -1)
    tex_attr, covered = texel_attributes(model.uv, model.face_uv, faces, attrs, resolution)
    pos, nrm, tip = tex_attr[..., :3], tex_attr[..., 3:6], tex_attr[..., 6]
    nrm = nrm / nrm.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    side = (nrm @ dorsal_dir.float())  # +1 on the back, -1 on the palm
    color = torch.as_tensor(ident.skin, dtype=torch.float32).expand(*pos.shape[:-1], 3).clone()
    color = color * (0.95 + 0.08 * _value_noise(pos, 0.015, ident.seed))[..., None]
    palm = torch.sigmoid(-side / 0.15)
    color = color * (1 - palm[..., None]) + (color + ident.palm_lighten * (1 - color) * torch.tensor([1.0, 0.85, 0.85])) * palm[..., None]
    # palm creases: dark thin curves (iso-lines of smooth noise restricted to the palm)
    crease = _value_noise(pos, 0.03, ident.seed + 11)
    lines = torch.exp(-((crease - 0.5) / 0.012) ** 2) * palm * (1 - tip.clamp(0, 1))
    color = color * (1 - ident.palm_line_strength * 0.45 * lines[..., None])
    for (x, y, z, r) in ident.moles:
        d = (pos - torch.tensor([x, y, z])).norm(dim=-1)
        color = _mix(color, (0.23, 0.14, 0.09), torch.sigmoid((r - d) / (0.15 * r)))
    for (x0, y0, z0, x1, y1, z1, w) in ident.scars:
        a, b = torch.tensor([x0, y0, z0]), torch.tensor([x1, y1, z1])
        t = ((pos - a) @ (b - a) / ((b - a) @ (b - a))).clamp(0, 1)
        d = (pos - (a + t[..., None] * (b - a))).norm(dim=-1)
        color = _mix(color, torch.clamp(torch.tensor(ident.skin) * torch.tensor([1.1, 0.85, 0.85]) + 0.08, 0, 1), torch.sigmoid((w - d) / (0.25 * w)))
    # nails: the back of the fingertips
    nail = torch.sigmoid((tip - 0.6) / 0.05) * torch.sigmoid((side - 0.45) / 0.08)
    nail_color = ident.nail_polish if ident.nail_polish is not None else tuple(float(c) for c in np.clip(np.array(ident.skin) * 1.12 + 0.06, 0, 1))
    color = _mix(color, nail_color, nail)
    tex = color.clamp(0, 1).numpy().astype(np.float32)
    return dilate_texture(tex, covered.numpy())
