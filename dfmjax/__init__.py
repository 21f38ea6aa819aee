"""dfmjax: deep functional maps for direct and symmetric shape correspondence in JAX.

The library reads bottom-up in the order the data flows:

* geometry (numpy/scipy, cached): :mod:`dfmjax.mesh`, :mod:`dfmjax.spectral`,
  :mod:`dfmjax.geodesic`
* data: :mod:`dfmjax.datasets`, :mod:`dfmjax.synthetic`
* differentiable (JAX): :mod:`dfmjax.features`, :mod:`dfmjax.fmaps`,
  :mod:`dfmjax.losses`, :mod:`dfmjax.pointmaps`, :mod:`dfmjax.zoomout`
* assembly: :mod:`dfmjax.model`, :mod:`dfmjax.train`, :mod:`dfmjax.inference`,
  :mod:`dfmjax.metrics`, :mod:`dfmjax.viz`

Map direction convention (as in pyFM): ``C_ab`` maps functions on shape a to
functions on shape b, shape ``(k_b, k_a)``; ``p2p_ba`` is a point map from b to a,
an integer array of length ``n_b`` indexing a's vertices.
"""

__version__ = "0.1.0"
