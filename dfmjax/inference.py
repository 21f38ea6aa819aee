"""The jit-compiled matcher: load a checkpoint once, match any two shapes.

>>> from dfmjax.inference import Matcher
>>> matcher = Matcher.from_checkpoint("benchmarks/checkpoints/faust")
>>> result = matcher.match(load_mesh("a.off"), load_mesh("b.off"))
>>> result.refined["direct_ab"]        # (n_a,) vertex of b for every vertex of a

Shapes of any vertex count are padded to buckets (multiples of ``quantum``) so
that a new shape rarely triggers a new compilation. Everything per shape
(pre-processing, eigenbasis, descriptors) is computed once and reused across
the pairs it takes part in.

Point-map names follow the map direction: ``direct_ab`` sends every vertex of
a to a vertex of b (left to left), ``symmetric_ab`` sends it to the mirrored
vertex of b (left to right), ``self_a`` is a's own reflectional symmetry.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Dict, List, NamedTuple, Optional, Sequence, Tuple

import jax
import jax.numpy as jnp
import numpy as np

from dfmjax import baselines, match_run, proxy as proxies
from dfmjax.adapt import AdaptConfig, adapt_meshes
from dfmjax.alignment import AlignConfig, align_meshes, rotate_mesh
from dfmjax.batching import basis_size, bucket, pad_sizes, preprocess_mesh, unit_area_basis
from dfmjax.candidates import CandidateConfig, KINDS, axiomatic_fmaps, kind_of, select
from dfmjax.checkpoint import load_params
from dfmjax.errors import DfmError
from dfmjax.fmaps import SixMaps, six_fmaps
from dfmjax.map_energy import PairGeometry, pair_geometry
from dfmjax.match_result import POINT_MAPS, MatchResult  # re-exported: the record lives there
from dfmjax.mesh import Mesh
from dfmjax.model import ModelConfig, shape_descriptors, shape_features, shape_record
from dfmjax.orientation import orient_mesh
from dfmjax.partial import warn_if_partial
from dfmjax.pointmaps import p2p_from_fmap
from dfmjax.pretrained import checkpoint_path, matcher_defaults
from dfmjax.refine import P2P_SPEC, PRESETS, RefineConfig, needed_maps, refine_six
from dfmjax.surface import farthest_point_sample

__all__ = ["Matcher", "PreparedShape", "MatchResult", "POINT_MAPS"]

class PreparedShape(NamedTuple):
    """One shape ready for the network: padded record, padded full eigenbasis, sizes."""

    name: str
    n: int
    record: Dict[str, np.ndarray]
    evecs: np.ndarray  # (N_pad, K) float32, zero rows on padding
    evals: np.ndarray  # (K,) float32
    mask: np.ndarray  # (N_pad,) float32
    mass: np.ndarray  # (N_pad,) float32 lumped vertex areas of the unit-area shape, 0 on padding
    samples: Optional[np.ndarray] = None  # (s,) int32 farthest-point samples (sub-sampled ZoomOut only)
    vertex_to_point: Optional[np.ndarray] = None  # (N_pad,) int32 each vertex's feature point (0 on padding)
    xyz: Optional[np.ndarray] = None  # (N_pad, 3) float32 vertex positions, 0 on padding (pair consensus)
    geometry: Optional[PairGeometry] = None  # what the label-free energies read (candidate selection)
    axiomatic: Optional[baselines.ShapeOperators] = None  # the axiomatic candidates' operators
    point_cloud: bool = False  # no faces (dfmjax.point_cloud): no axiomatic candidate


def _check_finite(name_a: str, name_b: str, maps, refined_ok) -> None:
    """NaN/inf in a functional map makes every point map garbage: an error naming the pair."""
    bad = [f for f, m in zip(SixMaps._fields, maps) if not bool(jnp.isfinite(m).all())]
    bad += [f"ZoomOut-refined {n}" for n, ok in refined_ok.items() if not bool(ok)]
    if bad:
        what = f"shape {name_a}" if name_a == name_b else f"pair {name_a} -> {name_b}"
        raise DfmError(f"non-finite functional maps ({what}): NaN/inf in {', '.join(bad)} (NaN network weights, "
                       "collapsed descriptors or an unregularised solve); no point map was made from them")


class Matcher:
    """A trained dual Siamese network ready to match shapes.

    Args:
      model: the network's :class:`~dfmjax.model.ModelConfig`.
      params: its parameters.
      k_refine: ZoomOut's final basis size (paper: 100); 0 disables refinement.
      zoomout_step: ZoomOut's basis increment (paper: 1); default: ``refinement``'s
        ``step`` (1 unless that says otherwise).
      quantum: vertex/point counts are padded up to multiples of this.
      refinement: how the maps are refined (:class:`dfmjax.refine.RefineConfig`; its
        ``k_end`` is ``k_refine``, and its ``step`` is ``zoomout_step`` when that is given).
        Default: the paper's ZoomOut on each map. ``Matcher.FAST`` iterates on 2,000
        farthest-point samples per shape and adds 5 eigenfunctions a step (14 iterations
        instead of 70); on the validation split its errors are within 1% of the paper's
        refinement, the symmetric maps 2% better (``benchmarks/results/refine_ablation.md``,
        ``sub2000_step5``; speed: ``matcher.json``).
      readout_feature_weight: when > 0, :meth:`match_prepared` also gives the feature
        read-out (``MatchResult.readout``): each raw functional map's one nearest-neighbour
        step at the network's k, with the per-vertex features beside the spectral embedding
        at this weight (:func:`dfmjax.refine.feature_guides`; a ZoomOut of no iteration), in
        the pairing the map was solved with. No refinement: the network's output read with
        its features as well as its functional map.
      candidates: a :class:`dfmjax.candidates.CandidateConfig`: besides the network's maps,
        refine the axiomatic ones and keep per kind the one with the lower label-free energy,
        with a confidence for every map; ``None``: the network's refined maps alone.
    """

    FAST = PRESETS["fast"]
    #: The refinement chosen on FAUST_r's validation split for the point-loss models
    #: (:data:`dfmjax.refine.PRESETS` ``"guided"``): feature-guided ZoomOut, 5 eigenfunctions a
    #: step, guide weight 0.5 (self maps 1.0, kept involutions), then the symmetric maps' pair
    #: consensus (``refine_point10k_pair.md``). It needs a model with per-vertex features.
    GUIDED = PRESETS["guided"]

    def __init__(self, model: ModelConfig, params, k_refine: Optional[int] = None, zoomout_step: Optional[int] = None,
                 quantum: int = 512, use_cache: bool = True, refinement: Optional[RefineConfig] = None,
                 readout_feature_weight: float = 0.0, candidates: Optional[CandidateConfig] = None):
        self.model = model
        self.params = params
        self.adapt_losses = None  # set on the matcher that :meth:`adapted` returns
        self.candidates = candidates
        base = refinement or RefineConfig()
        # k_refine / zoomout_step are shorthands for refinement's k_end / step: never a silent override
        if refinement is not None and k_refine not in (None, 0) and int(k_refine) != refinement.k_end:
            raise ValueError(f"k_refine={k_refine} disagrees with refinement.k_end={refinement.k_end}: give one")
        if refinement is not None and zoomout_step is not None and int(zoomout_step) != refinement.step:
            raise ValueError(f"zoomout_step={zoomout_step} disagrees with refinement.step={refinement.step}: give one")
        self.k_refine = int(base.k_end if k_refine is None else k_refine)
        self.zoomout_step = int(base.step if zoomout_step is None else zoomout_step)
        self.refinement = dataclasses.replace(base, k_end=max(self.k_refine, 1), step=self.zoomout_step)
        self.quantum = int(quantum)
        self.readout_feature_weight = float(readout_feature_weight)
        if not self.readout_feature_weight >= 0:
            raise ValueError(f"readout_feature_weight must be >= 0, got {readout_feature_weight}")
        self.use_cache = use_cache
        self._mod = model.backbone_module()
        self._bcfg = model.backbone_config()
        self._k_basis = basis_size(model, self.k_refine)
        self._desc = jax.jit(functools.partial(shape_descriptors, cfg=model))
        self._pair_jit = {}
        self._feats = None

    @property
    def refines(self) -> bool:
        """Whether :meth:`match` refines: a ZoomOut beyond the network's k, or a feature-guided
        read-out at k (``RefineConfig(k_end=k, feature_weight=w)``)."""
        return self.k_refine > self.model.k or (self.k_refine == self.model.k and self.refinement.guided)

    @classmethod
    def from_checkpoint(cls, path: str, **kw) -> "Matcher":
        """Load the latest (or the given ``checkpoints/<step>``) checkpoint of a training workdir."""
        cfg, params, _ = load_params(path)
        return cls(cfg.model, params, **kw)

    @classmethod
    def pretrained(cls, name: str = "faust", **kw) -> "Matcher":
        """Load a checkpoint shipped with the package (``dfmjax/pretrained/``; works after a plain
        ``pip install``). ``name``: a registered model or alias (:func:`dfmjax.pretrained.available`;
        ``"faust"``: the default human model). What each model expects: :data:`dfmjax.pretrained.MODELS`.

        The model's validated defaults (:func:`dfmjax.pretrained.matcher_defaults`: its refinement,
        candidates and read-out) apply unless ``kw`` names them."""
        return cls.from_checkpoint(checkpoint_path(name), **{**matcher_defaults(name), **kw})

    # ---- per shape ------------------------------------------------------------------------
    def prepare(self, mesh: Mesh) -> PreparedShape:
        """Pre-process one shape (cached by content) and pad it to its bucket.

        One eigensolve (unit-area mesh) serves the maps, ZoomOut and the backbone; only
        point counts are bucketed (:func:`dfmjax.batching.pad_sizes`). A point cloud (no faces):
        :func:`dfmjax.point_cloud.prepare_point_cloud`."""
        if mesh.n_faces == 0:
            from dfmjax.point_cloud import prepare_point_cloud

            return PreparedShape(**prepare_point_cloud(self, mesh))
        mesh = orient_mesh(mesh)
        inputs, basis = preprocess_mesh(mesh, self.model, self._k_basis, use_cache=self.use_cache)
        sizes = pad_sizes(self._mod, [self._mod.sizes(inputs)], self.quantum)
        record = shape_record(self._mod.pad(inputs, sizes), basis.evecs, basis.evals, self.model.k)
        n_pad = bucket(mesh.n_vertices, self.quantum)
        evecs = np.zeros((n_pad, self._k_basis), np.float32)
        evecs[: mesh.n_vertices] = basis.evecs
        mask = np.zeros(n_pad, np.float32)
        mask[: mesh.n_vertices] = 1
        mass = np.zeros(n_pad, np.float32)
        mass[: mesh.n_vertices] = basis.mass
        samples = None
        if self.refinement.n_samples:  # a fixed count (static shapes); a smaller mesh repeats samples
            fps = farthest_point_sample(mesh.vertices, self.refinement.n_samples)
            samples = np.resize(fps, self.refinement.n_samples).astype(np.int32)
        v2p = np.zeros(n_pad, np.int32)  # KPConv's features live on sub-sampled points, DiffusionNet's on vertices
        v2p[: mesh.n_vertices] = inputs["vertex_to_point"]
        xyz = np.zeros((n_pad, 3), np.float32)
        xyz[: mesh.n_vertices] = mesh.vertices
        geometry = axiomatic = None
        if self.candidates is not None:
            acfg = self.candidates.axiomatic_cfg
            full = unit_area_basis(mesh, max(self._k_basis, acfg.k_descr, acfg.k_refine), self.use_cache)
            geometry = pair_geometry(mesh.vertices, mesh.faces, full.mass, full.evecs[:, : self.model.k],
                                     full.evals[: self.model.k])
            if self.candidates.axiomatic:
                if acfg.k != self.model.k:
                    raise ValueError(f"axiomatic_cfg.k={acfg.k} must be the network's k={self.model.k}")
                axiomatic = baselines.shape_operators(mesh, full, acfg, self.use_cache)
        return PreparedShape(mesh.name, mesh.n_vertices, record, evecs, basis.evals.astype(np.float32), mask, mass,
                             samples, v2p, xyz, geometry, axiomatic)

    def descriptors(self, shape: PreparedShape):
        """Spectral descriptors ``(F̂1, F̂2)``, each ``(k, D)``, of a prepared shape."""
        rec = jax.tree_util.tree_map(jnp.asarray, shape.record)
        return self._desc(self.params, record=rec)

    def vertex_features(self, shape: PreparedShape):
        """Per-vertex ``[Feat1, Feat2]``, ``(n_pad, 2 D)`` (zero on padding), for feature-guided
        refinement (``RefineConfig.feature_weight``). A backbone that computes its features on
        sub-sampled points (KPConv) gives each vertex those of its nearest point."""
        if self._feats is None:
            def feats(params, record, vertex_to_point):
                f1, f2 = shape_features(params, self.model, record)
                return jnp.concatenate([f1, f2], axis=1)[vertex_to_point]

            self._feats = jax.jit(feats)
        rec = jax.tree_util.tree_map(jnp.asarray, shape.record)
        v2p = np.arange(len(shape.mask), dtype=np.int32) if shape.vertex_to_point is None else shape.vertex_to_point
        return self._feats(self.params, rec, jnp.asarray(v2p)) * jnp.asarray(shape.mask)[:, None]

    # ---- per pair ---------------------------------------------------------------------------
    def _pair_fn(self, which: Tuple[str, ...], refine: bool):
        key = (which, refine)
        if key not in self._pair_jit:
            k, lam, rcfg = self.model.k, self.model.lam, self.refinement

            def fn(desc_a, desc_b, evals_a, evals_b, evecs_a, evecs_b, mask_a, mask_b, mass_a, mass_b, samp_a, samp_b,
                   feats_a=None, feats_b=None, xyz_a=None, xyz_b=None):
                maps = six_fmaps(desc_a[0], desc_a[1], desc_b[0], desc_b[1], evals_a[:k], evals_b[:k], lam)
                ev = {"a": (evecs_a, mask_a, mass_a), "b": (evecs_b, mask_b, mass_b)}
                raw = {}
                for name in which:
                    field, src, tgt = P2P_SPEC[name]
                    # p2p from C_src->tgt sends tgt vertices to src vertices.
                    raw[name] = p2p_from_fmap(getattr(maps, field), ev[src][0], ev[tgt][0], mask_a=ev[src][1])
                refined, refined_ok, readout = {}, {}, {}
                shapes = {"a": {"evecs": evecs_a, "mask": mask_a, "mass": mass_a, "samples": samp_a,
                                "features": feats_a, "xyz": xyz_a},
                          "b": {"evecs": evecs_b, "mask": mask_b, "mass": mass_b, "samples": samp_b,
                                "features": feats_b, "xyz": xyz_b}}
                if refine:
                    refined, C_end = refine_six(maps, shapes, which, rcfg, return_fmaps=True)
                    refined_ok = {name: jnp.isfinite(C).all() for name, C in C_end.items()}
                if self.readout_feature_weight:  # a ZoomOut of no iteration: the read-out alone
                    readout = refine_six(maps, shapes, which, RefineConfig(
                        k_end=k, feature_weight=self.readout_feature_weight))
                return maps, raw, (refined, refined_ok), readout

            self._pair_jit[key] = jax.jit(fn)
        return self._pair_jit[key]

    def _refine_fn(self, which: Tuple[str, ...], rcfg: RefineConfig):
        """jit-compiled :func:`dfmjax.refine.refine_six` of given functional maps (the candidates)."""
        key = ("refine", which, rcfg)
        if key not in self._pair_jit:
            def fn(maps, evecs_a, evecs_b, mask_a, mask_b, mass_a, mass_b, samp_a, samp_b, feats_a, feats_b,
                   xyz_a, xyz_b):
                shapes = {"a": {"evecs": evecs_a, "mask": mask_a, "mass": mass_a, "samples": samp_a,
                                "features": feats_a, "xyz": xyz_a},
                          "b": {"evecs": evecs_b, "mask": mask_b, "mass": mass_b, "samples": samp_b,
                                "features": feats_b, "xyz": xyz_b}}
                return refine_six(maps, shapes, which, rcfg)

            self._pair_jit[key] = jax.jit(fn)
        return self._pair_jit[key]

    def match_prepared(self, a: PreparedShape, b: PreparedShape, which: Sequence[str] = POINT_MAPS,
                       refine: bool = True, desc_a=None, desc_b=None, feats_a=None, feats_b=None) -> MatchResult:
        """Match two prepared shapes. Their descriptors (:meth:`descriptors`) and, for
        feature-guided refinement, their per-vertex features (:meth:`vertex_features`) may be
        passed in to reuse them across pairs."""
        which = tuple(which)
        for w in which:
            P2P_SPEC[w]
        asked = which
        choose = self.candidates is not None and refine and self.refines
        if choose and self.candidates.energy == "bijectivity":  # it needs each map's reverse
            which = tuple(n for n in P2P_SPEC if n in {m for w in which for m in KINDS[kind_of(w)]})
        desc_a = self.descriptors(a) if desc_a is None else desc_a
        desc_b = self.descriptors(b) if desc_b is None else desc_b
        refine = refine and self.refines
        feats = (None, None)
        if (refine and self.refinement.guided) or self.readout_feature_weight:
            feats = (self.vertex_features(a) if feats_a is None else feats_a,
                     self.vertex_features(b) if feats_b is None else feats_b)
        maps, raw, (refined, refined_ok), readout = self._pair_fn(which, refine)(
            desc_a, desc_b, a.evals, b.evals, a.evecs, b.evecs, a.mask, b.mask, a.mass, b.mass, a.samples, b.samples,
            *feats, **({"xyz_a": a.xyz, "xyz_b": b.xyz} if refine and self.refinement.pair_consensus else {})
        )
        _check_finite(a.name, b.name, maps, refined_ok)
        n_of = {"a": a.n, "b": b.n}

        def cut(d):
            return {name: np.asarray(v)[: n_of[P2P_SPEC[name][2]]].astype(np.int64) for name, v in d.items()}

        maps = SixMaps(*(np.asarray(m) for m in maps))
        raw, refined, readout = cut(raw), cut(refined), cut(readout)
        extra = {}
        if choose:
            cands = {"network": refined}
            if self.candidates.axiomatic and not (a.point_cloud or b.point_cloud):  # faces needed
                if a.axiomatic is None or b.axiomatic is None:
                    raise ValueError("shapes were prepared by a matcher without axiomatic candidates")
                k = self.model.k
                fields = axiomatic_fmaps({"a": a.axiomatic, "b": b.axiomatic},
                                         needed_maps(which, self.refinement) + list(which), self.candidates.axiomatic_cfg)
                zero = np.zeros((k, k), np.float32)
                start = SixMaps(*(jnp.asarray(fields.get(f, zero)) for f in SixMaps._fields))
                plain = RefineConfig(k_end=self.k_refine, step=5)
                for cand in self.candidates.axiomatic:
                    rcfg = plain if cand == "axiomatic" else self.refinement
                    p2p = self._refine_fn(which, rcfg)(start, a.evecs, b.evecs, a.mask, b.mask, a.mass, b.mass,
                                                       a.samples, b.samples, *(feats if rcfg.guided else (None, None)),
                                                       *((a.xyz, b.xyz) if rcfg.pair_consensus else (None, None)))
                    cands[cand] = cut(p2p)
            refined, chosen, energies, conf = select(cands, {"a": a.geometry, "b": b.geometry}, self.candidates)
            extra = dict(confidence={n: conf[n] for n in asked}, chosen={n: chosen[n] for n in asked},
                         candidates={c: {n: m[n] for n in asked} for c, m in cands.items()},
                         energies={c: {n: e[n] for n in asked} for c, e in energies.items()})
        keep = lambda d: {n: v for n, v in d.items() if n in asked}
        return MatchResult(maps, keep(raw), keep(refined), keep(readout), **extra)

    def adapted(self, meshes: Sequence[Mesh], adapt=200, progress: bool = False) -> "Matcher":
        """A matcher whose weights are fine-tuned on ``meshes`` (a pair or a collection) with
        the unsupervised loss (test-time adaptation, :mod:`dfmjax.adapt`; no ground truth).

        ``adapt``: the number of steps, or a :class:`dfmjax.adapt.AdaptConfig`. This
        matcher is left as it is; the new one shares its compiled functions, and its
        ``adapt_losses`` holds the ``(steps,)`` loss curve."""
        import copy

        acfg = adapt if isinstance(adapt, AdaptConfig) else AdaptConfig(steps=adapt)
        new = copy.copy(self)
        new.params, new.adapt_losses = adapt_meshes(self.model, self.params, [orient_mesh(m) for m in meshes], acfg,
                                                    progress=progress, use_cache=self.use_cache, return_losses=True)
        return new

    def aligned(self, meshes: Sequence[Mesh], reference: Mesh, config=None) -> Tuple[List[Mesh], list]:
        """``meshes`` rotated into ``reference``'s frame by the test-time rotation search
        (:mod:`dfmjax.alignment`; xyz models only, no ground truth): ``(rotated meshes,
        alignments)``. ``reference``: a shape posed like the training set; ``config``: an
        :class:`dfmjax.alignment.AlignConfig`. Vertex order is kept, so point maps between
        the rotated meshes are point maps between the given ones."""
        meshes = [orient_mesh(m) for m in meshes]
        found = align_meshes(self.model, self.params, meshes, orient_mesh(reference), config or AlignConfig(),
                             use_cache=self.use_cache)
        return [rotate_mesh(m, a.rotation) for m, a in zip(meshes, found)], found

    def match(self, mesh_a: Mesh, mesh_b: Mesh, which: Sequence[str] = POINT_MAPS, refine: bool = True,
              adapt=None, align_to: Optional[Mesh] = None, proxy=None) -> MatchResult:
        """Match two meshes: six functional maps and the point maps (raw and refined).

        ``proxy``: a mesh of more than :data:`dfmjax.proxy.PROXY_ABOVE` vertices is matched
        through proxies of about :data:`dfmjax.proxy.PROXY_VERTICES` vertices and the maps lifted
        to every vertex (:func:`dfmjax.match_run.match_large`; ``fmaps``, ``confidence`` and
        ``energies`` are then the proxies'); ``False``: never, ``True``: always, or a
        :class:`dfmjax.proxy.ProxyConfig`.

        ``align_to``: a mesh posed like the training set; both meshes are first rotated into
        its frame (:meth:`aligned`; for xyz models brought shapes in any rotation).
        ``adapt``: ``None`` (the weights as loaded), or steps / an
        :class:`dfmjax.adapt.AdaptConfig` of test-time adaptation on this pair first
        (:meth:`adapted`; the matcher's own weights are not changed).
        A shape with an open boundary or much less area than its partner is reported by a
        :class:`dfmjax.partial.PartialShapeWarning`; a point cloud (no faces) is matched on its
        robust Laplacian (:mod:`dfmjax.point_cloud`)."""
        large = proxies.resolve(proxy, mesh_a, mesh_b)
        if large is not None:  # alignment and adaptation run on the proxies
            return match_run.match_large(self, mesh_a, mesh_b, which, refine, adapt, align_to, large)
        if align_to is not None:
            mesh_a, mesh_b = self.aligned([mesh_a, mesh_b], align_to)[0]
        if adapt:
            return self.adapted([mesh_a, mesh_b], adapt).match(mesh_a, mesh_b, which, refine, proxy=False)
        warn_if_partial(mesh_a, mesh_b)  # an open boundary or much less area: a PartialShapeWarning
        return self.match_prepared(self.prepare(mesh_a), self.prepare(mesh_b), which, refine)

    def symmetry(self, mesh: Mesh, refine: bool = True) -> Tuple[np.ndarray, np.ndarray]:
        """A shape's reflectional self-symmetry ``(raw, refined)`` point maps, ``(n,)`` each."""
        p = self.prepare(mesh)
        r = self.match_prepared(p, p, which=("self_a",), refine=refine)
        return r.raw["self_a"], r.refined.get("self_a")
