"""Feature extractors (backbones) for the dual Siamese network.

Every backbone module (``kpconv``, ``diffusionnet``) offers the same four
things, so that the model, training, inference and evaluation code never look
inside one:

``preprocess(mesh, basis, cfg) -> dict[str, np.ndarray]``
    numpy/scipy, not differentiated, cached on disk by content. Unpadded
    arrays for one shape. It always contains

    * ``"xyz"``: ``(p, 3) float32`` positions of the *feature points* (the
      points where descriptors live: sub-sampled points for KPConv, the mesh
      vertices for DiffusionNet), in the mesh's own coordinates after
      :func:`dfmjax.mesh.normalize_area`-style scaling chosen by the backbone;
    * ``"vertex_idx"``: ``(p,) int32`` the mesh vertex each feature point sits
      on (its nearest vertex), used to restrict the eigenbasis for the
      spectral projection;
    * ``"vertex_to_point"``: ``(n,) int32`` for every mesh vertex, the
      nearest feature point (to carry descriptors to every vertex).

``sizes(inputs) -> dict[str, int]``
    the sizes of the padded axes of one shape's inputs (e.g. ``{"p": 2113,
    "e": 40000}``), so that a batch can be padded to their element-wise max.

``pad(inputs, sizes) -> dict[str, np.ndarray]``
    pad one shape's inputs to ``sizes`` (each at least ``sizes(inputs)``);
    adds ``"mask"``: ``(P,) float32``, 1 on real feature points, 0 on padding.
    Padded entries never change the outputs on real points.

``Backbone(cfg)``: a ``flax.linen.Module``
    ``__call__(inputs: dict[str, jax.Array]) -> (P, D) float32`` descriptors on
    the (padded) feature points of ONE shape, zero on padded rows. Batched with
    ``jax.vmap`` over shapes by the caller.

``augment(inputs, key, cfg) -> inputs`` (jax, pure)
    training-time data augmentation of one shape's (padded) inputs from a PRNG
    key: random rotation about the vertical (y) axis and small anisotropic
    scaling of ``xyz`` (and of whatever the backbone derives from it).
"""

from typing import Any

__all__ = ["get_backbone"]


def get_backbone(name: str) -> Any:
    """The backbone module by name: ``"kpconv"`` or ``"diffusionnet"``."""
    if name == "kpconv":
        from dfmjax.features import kpconv

        return kpconv
    if name == "diffusionnet":
        from dfmjax.features import diffusionnet

        return diffusionnet
    from dfmjax.errors import DfmError

    raise DfmError(f"unknown backbone {name!r}: expected 'kpconv' or 'diffusionnet'")
