"""Built-in scenes: the paper's problems and the verification cases, as validated data."""
from fecrk.scenes.base import COMMON_FIELDS, Field, Scene, SceneError
from fecrk.scenes.cavity import Cavity
from fecrk.scenes.hourglass_cube import HourglassCube
from fecrk.scenes.penetration import Penetration
from fecrk.scenes.shear_block import ShearBlock
from fecrk.scenes.slab_blast import SlabBlast
from fecrk.scenes.txc import TXC
from fecrk.scenes.uuc import UUC
from fecrk.scenes.wave_bar import WaveBar

SCENES = {cls.name: cls for cls in (WaveBar, HourglassCube, UUC, ShearBlock, TXC, SlabBlast, Penetration, Cavity)}


def get_scene(name: str):
    """Scene class by name; raises SceneError listing the known scenes."""
    try:
        return SCENES[name]
    except KeyError:
        raise SceneError(f"unknown scene {name!r}; available: {', '.join(sorted(SCENES))}") from None


__all__ = ["SCENES", "get_scene", "Scene", "SceneError", "Field", "COMMON_FIELDS"]
