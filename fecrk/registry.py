"""The built-in force contributors: one factory per line, asked in this order.

A factory takes ``(model, options)`` and returns the contributors (:mod:`fecrk.contributors`) this
model needs from it (an empty list when it needs none). A new element family, load or interaction
is one module plus one line here; a contributor for one run only goes through
``model.add_contributor``.
"""
from __future__ import annotations

from fecrk.contact import contacts
from fecrk.elements.hex_fe import HexFE
from fecrk.erosion import Erosion
from fecrk.elements.truss import trusses
from fecrk.loads import body_force, pressures
from fecrk.meshfree.coupling import HexRK


def hexahedra(model, options) -> list:
    """The model's parts as hexahedra: the FE family, and the RK/coupled family unless method = fe; with
    ``erosion`` (fe only) the erosion of FE points after each step."""
    fe = HexFE(model, options)
    families = [fe] if options.method == "fe" else [fe, HexRK(model, options, fe.state)]
    if options.erosion != "none":
        families.append(Erosion(model, options, fe.state))
    return families


FACTORIES = [
    contacts,          # first: it communicates inside forces(), before any contributor that may fail
    hexahedra,
    trusses,
    body_force,
    pressures,
]


def build(model, options) -> list:
    """Every built-in contributor the model needs, in :data:`FACTORIES` order; eroding contacts are told
    about erosion (``Erosion.listeners``), contacts with a particle thickness about spent RK points
    (``HexRK.spent_listeners``)."""
    built = [c for factory in FACTORIES for c in factory(model, options)]
    everyone = built + list(model.contributors)
    erosion = [c for c in built if c.name == "erosion"]
    if erosion:
        erosion[0].listeners += [c.on_erosion for c in everyone
                                 if getattr(getattr(c, "spec", None), "eroding", False)]
    rk = [c for c in built if c.name == "hex-rk"]
    if rk:
        rk[0].spent_listeners += [c.on_spent for c in everyone
                                  if getattr(getattr(c, "spec", None), "particle_thickness", 0.0) > 0.0]
    return built
