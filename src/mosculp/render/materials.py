"""Materials and lights of the renderer (the choices of the original rendering window).

A material is a few numbers the fragment shader reads per body part: a base colour
(linear RGB), a procedural pattern, specular strength and exponent, and opacity.
"""
from __future__ import annotations

from dataclasses import dataclass

from ..errors import MosculpError

# pattern codes read by the shader (gl.py)
PLAIN, WOOD, MARBLE, LEATHER, TARP, METAL, GLASS, ORIGINAL = range(8)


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


def part_materials(spec: str, parts: tuple[str, ...]) -> dict[str, str]:
    """``"marble"`` or ``"marble,hand.L=metal,torso=wood"`` -> {atomic part: material name}.

    The first bare name is the default for every part; ``part=material`` entries override
    (a group name such as ``arms`` or ``body`` sets all its parts)."""
    from ..sculpture.parts import resolve
    out = {p: "marble" for p in parts}
    for item in (s.strip() for s in spec.split(",") if s.strip()):
        name, _, mat = item.rpartition("=")
        if mat not in MATERIALS:
            raise MosculpError(f"unknown material {mat!r}: choose from {', '.join(MATERIALS)}")
        try:
            targets = parts if not name else tuple(resolve(name))
        except KeyError:
            raise MosculpError(f"materials: unknown body part {name!r}") from None
        for p in targets:
            out[p] = mat
    return out


def lights(spec: str) -> tuple[str, ...]:
    """``"left,top"`` -> the enabled lights (at least one)."""
    out = tuple(s.strip() for s in spec.split(",") if s.strip())
    bad = [s for s in out if s not in LIGHTS]
    if bad or not out:
        raise MosculpError(f"lights: {spec!r}: choose one or more of {', '.join(LIGHTS)}")
    return out
