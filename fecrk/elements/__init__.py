"""Element families: one module each, one contract (:mod:`fecrk.contributors`).

* :mod:`fecrk.elements.hex_ops`: operators of the 8-node hexahedron that every hexahedral family
  shares (Walsh transform, exact volume and its derivatives, hourglass vectors, corner Jacobians);
* :mod:`fecrk.elements.hex_fe`: the one-point FE hexahedron in SIMD batches;
* :mod:`fecrk.elements.hex_rk`: RK and coupled points on the same Gauss points.
"""
