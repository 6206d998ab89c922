"""The avatar G = {M, C, W, E} (paper Sec. 3.2) and its ``render(R, θ, ψ)``.

* **M**: the canonical surface. ``method="havefun"``: a DMTet (per-vertex SDF and bounded
  displacement on a tet grid around the template, SDF initialised from it) extracted by marching
  tets; ``"template"``: the Anny template mesh itself, fixed (a baseline); ``"static"``: the DMTet
  without skinning, every image treated as one static scene (a baseline).
* **W, E**: per mesh vertex, the skinning weights and expression blendshapes of the nearest point of
  the canonical template (Eq. 7), recomputed on the device whenever M changes.
* **C**: the texture field (hash grid + MLP), queried at the canonical surface point of each pixel.

Rendering (Eq. 8–9): LBS of M to the pose of each view (``G(θ)·G(θ_c)⁻¹``, expressions applied in
canonical space), rasterisation, texture-field lookup at the interpolated canonical points,
antialiasing; outputs RGB, mask, normal and depth images.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Optional

import torch
from torch import nn

from havefun.body import ModelFileError, canonical_to_pose, load_model
from havefun.body.base import ParametricModel
from havefun.geometry import DMTet, TemplateMesh, require_nonempty, transfer_skinning
from havefun.geometry.drivable import DrivableMesh
from havefun.geometry.openings import cap_openings, cut_openings, template_openings
from havefun.io import atomic_path
from havefun.render import Cameras, render_mesh, vertex_normals
from havefun.texture import TextureField

__all__ = ["TextureConfig", "RepresentationConfig", "AvatarConfig", "Avatar", "DrivableMesh", "METHODS", "load_avatar_model"]

METHODS = ("havefun", "template", "static")


@dataclass
class TextureConfig:
    n_levels: int = 16
    base_res: int = 16
    max_res: int = 2048
    log2_hashmap_size: int = 19
    n_features: int = 2
    hidden: int = 64
    n_hidden_layers: int = 2


@dataclass
class RepresentationConfig:
    """The representation (:class:`AvatarConfig` less the method): the reconstruction app's ``model`` group
    extends it (:class:`havefun.config.ModelConfig`)."""

    grid: str = "48"  # tet-grid preset (havefun.geometry.GRID_PRESETS) or a number of cells (the CPU default preset's)
    grid_shape: str = "box"  # cube (the paper's) | box (cells along the longest side, fewer elsewhere)
    margin: float = 0.1  # grid margin around the template box (fraction of its size)
    max_disp_cells: float = 0.25
    # a learned translation of the whole canonical surface (havefun/static; 3 parameters): corrects
    # a misplaced template (a fitted shape that moves the Anny hand ~1-2 cm against its root)
    offset: bool = False
    # keep the template's own openings (the hand's wrist): the DMTet's faces across them are cut
    # (havefun.geometry.openings; a closed template such as the Anny body has none)
    openings: bool = False
    # cap the template's openings (havefun.geometry.openings.cap_openings) for the DMTet's signed
    # distance, its initial fit and skinning: the hand's open wrist starts as a flat lid on its rim
    # instead of a staircase (val hand: masked PSNR +0.44 dB with the geometry frozen; docs/RESULTS.md)
    cap: bool = True
    # steps of the initial fit of the DMTet's SDF to the template (DMTet.fit_to_mesh_: the extracted
    # surface starts on the template instead of inside it, by its chords); 0 = the signed distance as is
    init_fit_steps: int = 20
    # the outputs' surface (the final mesh, its statistics, renders, evaluation, exports) with the SDF's enclosed
    # voids counted inside (havefun.geometry.voids): a surface that swells over a concave part of the template can
    # close off a pocket, extracted as a second closed shell inside the first (val body: the second component of 1 of
    # 6 subjects at 2 and at 4 shots). Nothing a camera sees changes; the training loop's extractions skip it (its cost).
    fill_voids: bool = True
    # every extraction, in training and for the outputs, with the SDF's inside regions not joined to the largest
    # counted outside (havefun.geometry.voids.detached_inside): the surface is one solid, without loose fragments
    drop_islands: bool = False
    texture: TextureConfig = field(default_factory=TextureConfig)


@dataclass
class AvatarConfig(RepresentationConfig):
    """Representation settings and the method (``havefun`` | ``template`` | ``static``)."""

    method: str = "havefun"

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"AvatarConfig: method must be one of {METHODS}, got {self.method!r}")

    @classmethod
    def of(cls, representation: RepresentationConfig, method: str = "havefun") -> "AvatarConfig":
        """The avatar config of ``representation``'s fields (an app's ``model`` group, whatever it adds) and ``method``."""
        kw = {f.name: getattr(representation, f.name) for f in fields(RepresentationConfig)}
        kw["grid"] = str(kw["grid"])
        return cls(method=method, **kw)


class Avatar(nn.Module):
    """An animatable avatar for one subject (``model`` and its ``shape``)."""

    def __init__(self, model: ParametricModel, shape: torch.Tensor, cfg: AvatarConfig, *, init_geometry: bool = True) -> None:
        super().__init__()
        self.model = model
        self.cfg = cfg
        self.method = cfg.method
        shape = torch.as_tensor(shape, dtype=torch.float32, device=model.device).reshape(1, -1)
        self.register_buffer("shape", shape)
        verts, faces = model.template(shape)
        verts = verts.detach()
        self.register_buffer("template_verts", verts)
        # the template's faces as the renderer takes them, made once: one tensor every iteration, so
        # the per-tensor caches of the rasterizer (index range, antialias edge topology) hit
        self.register_buffer("template_faces", model.faces.to(torch.int32).contiguous(), persistent=False)
        self.template = TemplateMesh(verts, faces)
        if self.method in ("havefun", "static"):
            # the surface the DMTet starts from, is fitted to and takes its skinning from:
            # the template, its openings capped when cfg.cap (havefun.geometry.openings.cap_openings)
            capped = cap_openings(verts, faces) if cfg.cap else None
            expr = model.expr_dirs if model.num_expr > 0 else None
            if capped is not None and capped.loops:
                sv, sf = capped.verts, capped.faces
                self.surface = TemplateMesh(sv, sf)
                weights, expr = capped.extend(model.skin_weights), (capped.extend(expr) if expr is not None else None)
            else:
                sv, sf = verts, model.faces.to(torch.int32)
                self.surface = self.template
                weights = model.skin_weights
            # buffers (not saved): they follow the avatar's .to(device) like the model's own
            self.register_buffer("surface_weights", weights.detach().clone(), persistent=False)
            self.register_buffer("surface_expr", None if expr is None else expr.detach().clone(), persistent=False)
            grid = int(cfg.grid) if str(cfg.grid).isdigit() and cfg.grid_shape == "box" else cfg.grid
            # init_geometry=False (from_state): the SDF comes from the checkpoint, not from the template
            self.dmtet = DMTet.from_mesh(sv, sf, grid=grid, margin=cfg.margin, max_disp_cells=cfg.max_disp_cells, shape=cfg.grid_shape,
                                         init_sdf=init_geometry)
            lo, hi = self.dmtet.grid_verts.min(0).values, self.dmtet.grid_verts.max(0).values
            self.openings = template_openings(verts, faces) if cfg.openings else None
            if init_geometry and cfg.init_fit_steps > 0:
                self.dmtet.fit_to_mesh_(self.surface, steps=cfg.init_fit_steps, cut=self._cut)
        else:
            self.dmtet = None
            self.openings = None
            self.surface = self.template
            ext = verts.max(0).values - verts.min(0).values
            lo, hi = verts.min(0).values - cfg.margin * ext, verts.max(0).values + cfg.margin * ext
        self.texture = TextureField(lo.tolist(), hi.tolist(), **asdict(cfg.texture)).to(model.device)
        # canonical translation of the surface (AvatarConfig.offset); the skinning is transferred
        # before it, from the template the surface was initialised on
        self.offset = nn.Parameter(torch.zeros(3, device=model.device)) if cfg.offset and self.dmtet is not None else None
        self._transform_cache: dict = {}  # see _view_transforms

    # ------------------------------------------------------------------ geometry
    def _cut(self, mesh):
        """``mesh`` less its faces across the template's openings (AvatarConfig.openings)."""
        if self.openings is None or not len(self.openings):
            return mesh
        return cut_openings(mesh, self.openings, inset=0.5 * self.dmtet.cell_size)

    def geometry_parameters(self) -> list[nn.Parameter]:
        return [] if self.dmtet is None else [self.dmtet.sdf, self.dmtet.deform] + ([self.offset] if self.offset is not None else [])

    def extract(self, where: str = "Avatar.extract()", *, training: bool = False) -> DrivableMesh:
        """The current canonical mesh and its skinning (Eq. 6–7). Raises EmptySurfaceError.

        ``training``: the training loop's extraction, without the enclosed voids' fill
        (:attr:`RepresentationConfig.fill_voids`), which changes no rendered pixel; detached islands are dropped in
        both (:attr:`RepresentationConfig.drop_islands`), since they are seen."""
        model = self.model
        expr_dirs = model.expr_dirs if model.num_expr > 0 else None
        if self.dmtet is None:
            return DrivableMesh(self.template_verts, self.template_faces, model.skin_weights, expr_dirs)
        mesh = require_nonempty(self._cut(self.dmtet(fill_voids=self.cfg.fill_voids and not training, drop_islands=self.cfg.drop_islands)), where=where)
        W, E, _, _ = transfer_skinning(mesh.verts.detach(), self.surface, self.surface_weights, self.surface_expr)
        verts = mesh.verts if self.offset is None else mesh.verts + self.offset
        return DrivableMesh(verts, mesh.faces, W, E)

    def pose_vertices(self, mesh: DrivableMesh, pose: torch.Tensor, expression: Optional[torch.Tensor] = None, transl: Optional[torch.Tensor] = None) -> torch.Tensor:
        """Posed vertices ``[B, Vm, 3]`` of ``mesh`` for ``pose [B, J, 3]`` (Eq. 8)."""
        B = pose.shape[0]
        if self.method == "static":
            v = mesh.verts[None].expand(B, -1, -1)
            return v if transl is None else v + transl.reshape(B, 1, 3)
        return mesh.pose(pose, expression, transl, model=self.model, shape=self.shape)

    # ------------------------------------------------------------------ rendering
    def render(
        self,
        cameras: Cameras,
        pose: torch.Tensor,
        expression: Optional[torch.Tensor] = None,
        transl: Optional[torch.Tensor] = None,
        *,
        mesh: Optional[DrivableMesh] = None,
        background=(1.0, 1.0, 1.0),
    ):
        """Render ``len(cameras)`` views, view ``b`` in ``pose[b]`` (``[B, J, 3]``; ``[J, 3]`` = all).

        Returns :class:`havefun.render.RenderOutput` (rgb, mask, depth, normal, rast).
        ``mesh`` (from :meth:`extract`) can be passed to reuse one extraction for several calls.
        """
        B = len(cameras)
        if pose.ndim == 2:
            pose = pose[None].expand(B, -1, -1)
        if expression is not None and expression.ndim == 1:
            expression = expression[None].expand(B, -1)
        if transl is not None and transl.ndim == 1:
            transl = transl[None].expand(B, -1)
        mesh = mesh if mesh is not None else self.extract()
        if self.method == "static":
            posed = self.pose_vertices(mesh, pose, expression, transl)
            return render_mesh(posed, mesh.faces, cameras, color_fn=self.texture, canonical=mesh.verts, background=background,
                               normals_backend="warp")
        # views that share a pose (e.g. the head and hand crops of one image) share one posed mesh
        transforms, expr_u, index = self._view_transforms(pose, expression, transl)
        posed, normals = self._posed_mesh(mesh, transforms, expr_u)
        return render_mesh(posed, mesh.faces, cameras, color_fn=self.texture, canonical=mesh.verts, background=background,
                           mesh_index=index, normals=normals)

    def _posed_mesh(self, mesh: DrivableMesh, transforms: torch.Tensor, expr_u: Optional[torch.Tensor]):
        """``(posed [U, Vm, 3], unit vertex normals [U, Vm, 3])`` of ``mesh`` in the poses ``transforms``;
        reused from an earlier call on the same mesh object with equal transforms and expressions (and
        the same grad mode): one LBS and one normal computation per iteration for the views and crops."""
        use_expr = mesh.E is not None and expr_u is not None and expr_u.shape[-1] > 0
        e = expr_u if use_expr else None
        grad = torch.is_grad_enabled()
        for T, E, g, posed, normals in mesh._posed:
            if g == grad and (T is transforms or (T.shape == transforms.shape and torch.equal(T, transforms))) and (
                (E is None and e is None) or (E is not None and e is not None and E.shape == e.shape and torch.equal(E, e))
            ):
                return posed, normals
        posed = mesh.pose(transforms=transforms, expression=e)
        normals = vertex_normals(posed, mesh.faces, backend="warp")
        if len(mesh._posed) < 4 and not transforms.requires_grad and (e is None or not e.requires_grad):
            mesh._posed.append((transforms, e, grad, posed, normals))
        return posed, normals

    def _view_transforms(self, pose, expression, transl):
        """``(T [U, J, 4, 4], expression [U, K] or None, index [B] or None)``: the bone transforms of the
        views' distinct (pose, expression, translation) rows in order of first appearance, and the row of
        each view (None when all are distinct). Cached while the inputs are the same unchanged tensors
        and need no gradient (the training views' poses are fixed data), so neither the model's
        skeleton nor the comparison is recomputed every iteration."""
        inputs = (pose, expression, transl, self.shape)
        cacheable = not any(t is not None and t.requires_grad for t in inputs)
        key = tuple(None if t is None else (id(t), t._version) for t in inputs)
        hit = self._transform_cache.get(key) if cacheable else None
        if hit is not None and all((r is None and t is None) or (r is not None and r() is t) for r, t in zip(hit[0], inputs)):
            return hit[1]
        B = pose.shape[0]
        rows = [pose.detach().reshape(B, -1)]
        rows += [t.detach().reshape(B, -1).to(pose.dtype) for t in (expression, transl) if t is not None]
        uniq, inv = torch.unique(torch.cat(rows, 1), dim=0, return_inverse=True)
        index = None
        sel = torch.arange(B, device=pose.device)
        if uniq.shape[0] < B:
            U = uniq.shape[0]
            first = torch.full((U,), B, dtype=torch.long, device=pose.device).scatter_reduce(0, inv, sel, "amin")
            order = first.argsort()
            rank = torch.empty_like(order)
            rank[order] = torch.arange(U, device=pose.device)
            index, sel = rank[inv], first[order]
        pick = (lambda t: t) if index is None else (lambda t: None if t is None else t[sel])
        pose_u, expr_u, transl_u = pick(pose), pick(expression), pick(transl)
        value = (canonical_to_pose(self.model, pose_u, shape=self.shape, transl=transl_u), expr_u, index)
        if cacheable and not value[0].requires_grad:
            import weakref

            if len(self._transform_cache) >= 8:
                self._transform_cache.clear()
            self._transform_cache[key] = (tuple(None if t is None else weakref.ref(t) for t in inputs), value)
        return value

    # ------------------------------------------------------------------ checkpoints
    def state(self) -> dict:
        """Everything needed to rebuild the avatar: config, model kind, shape, parameters."""
        return {
            "format": "havefun-avatar",
            "version": 1,
            "kind": self.model.kind,
            "model": dict(getattr(self.model, "spec", {"backend": "anny", "kind": self.model.kind})),
            "config": asdict(self.cfg),
            "shape": self.shape.detach().cpu(),
            # the parametric model is rebuilt from its own cached asset, not stored here
            "state_dict": {k: v.detach().cpu() for k, v in self.state_dict().items() if not k.startswith("model.")},
        }

    @staticmethod
    def from_state(state: dict, model: Optional[ParametricModel] = None, device="cpu", model_dir=None) -> "Avatar":
        """Rebuild an avatar from :meth:`state`. The parametric model is ``model`` or the one the
        checkpoint names (``state["model"]``: backend and options; Anny when absent), loaded from
        ``model_dir`` when given (a SMPL-X / MANO file that moved since the reconstruction)."""
        if state.get("format") != "havefun-avatar":
            raise ValueError("Avatar.from_state(): not a HaveFun avatar checkpoint (missing format tag)")
        model = model or load_avatar_model(state, device=device, model_dir=model_dir)
        cfg = dict(state["config"])
        cfg.setdefault("cap", False)  # an avatar made before model.cap existed took its skinning from the open template
        tex = TextureConfig(**cfg.pop("texture"))
        avatar = Avatar(model, state["shape"].to(device), AvatarConfig(**cfg, texture=tex), init_geometry=False)
        missing, unexpected = avatar.load_state_dict(state["state_dict"], strict=False)
        missing = [k for k in missing if not k.startswith("model.")]
        if missing or unexpected:
            raise ValueError(f"Avatar.from_state(): checkpoint does not match the avatar config (missing {missing}, unexpected {unexpected})")
        return avatar.to(device)

    def save(self, path) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp:
            torch.save(self.state(), tmp)
        return path

    @staticmethod
    def load(path, device="cpu", model_dir=None) -> "Avatar":
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"Avatar.load(): no avatar checkpoint at {path}")
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
        except Exception as e:  # noqa: BLE001
            raise ValueError(f"Avatar.load(): {path} is not a readable checkpoint ({type(e).__name__}: {e})") from e
        if isinstance(state, dict) and "avatar" in state:
            state = state["avatar"]
        return Avatar.from_state(state, device=device, model_dir=model_dir)


def load_avatar_model(state: dict, device="cpu", model_dir=None) -> ParametricModel:
    """The parametric model an avatar checkpoint was made with (``state["model"]``, the model's
    ``spec``: backend, kind, model file and options), ``model_dir`` replacing the recorded file."""
    spec = dict(state.get("model") or {"backend": "anny", "kind": state["kind"]})
    kind = spec.pop("kind", state["kind"])
    if model_dir is not None:
        spec["model_dir"] = str(model_dir)
    try:
        return load_model(kind, device=device, **spec)
    except ModelFileError as e:
        raise ValueError(
            f"the avatar was made with the {spec.get('backend')} {kind} model at {spec.get('model_dir')}, which cannot be loaded "
            f"now ({e}); pass model_dir= pointing at the model file or its folder"
        ) from e
