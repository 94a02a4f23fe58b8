"""Materials and lights of the renderer (the choices of the original rendering window).

A material is a few numbers the fragment shader reads per body part: a base colour
(linear RGB), a procedural pattern, specular strength and exponent, and opacity. Which part
takes which material is a :class:`mosculp.config.Style`'s; the slots the shader reads are
:func:`mosculp.render.scene.material_slots`'s.
"""
from __future__ import annotations

from dataclasses import dataclass

# pattern codes read by the shader (gl.py): the materials', then the backdrop's
PLAIN, WOOD, MARBLE, LEATHER, TARP, METAL, GLASS, ORIGINAL, SHADOW_CATCHER, FLOOR, WALL = range(11)


@dataclass(frozen=True)
class Material:
    """``colour`` linear RGB 0-1; ``pattern`` one of the codes above; ``specular`` 0-1 strength;
    ``shininess`` Blinn-Phong exponent; ``alpha`` opacity (glass < 1)."""
    colour: tuple[float, float, float]
    pattern: int
    specular: float
    shininess: float
    alpha: float = 1.0


MATERIALS: dict[str, Material] = {
    "leather": Material((0.20, 0.085, 0.035), LEATHER, 0.35, 24.0),
    "tarp": Material((0.05, 0.22, 0.55), TARP, 0.08, 8.0),
    "wood": Material((0.42, 0.22, 0.09), WOOD, 0.20, 30.0),
    "marble": Material((0.86, 0.85, 0.82), MARBLE, 0.45, 60.0),
    "metal": Material((0.75, 0.76, 0.78), METAL, 1.00, 140.0),
    "glass": Material((0.75, 0.90, 0.95), GLASS, 1.00, 160.0, alpha=0.35),
    "original": Material((0.6, 0.6, 0.6), ORIGINAL, 0.15, 20.0),
    "plain": Material((0.6, 0.6, 0.6), PLAIN, 0.25, 30.0),   # the part's colour from parts.COLOURS
}

LIGHTS = ("left", "right", "top")

# the backdrop: the video's floor takes shadows only; the synthetic scene's floor boards and wall
CATCHER = Material((0, 0, 0), SHADOW_CATCHER, 0, 1)
SCENE_FLOOR = Material((0.55, 0.42, 0.30), FLOOR, 0.5, 80.0)
SCENE_WALL = Material((0.80, 0.78, 0.74), WALL, 0.02, 4.0)
