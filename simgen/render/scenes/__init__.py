"""Procedural scenes (tunnel, night road) and your own glTF/OBJ scenes (``file``) for
:mod:`simgen.render.renderer`.

``SCENES`` maps a scene name to its builder ``build(recipe, frame_index, seed,
lateral_offset_m=0.0) -> SceneDescription`` (pure numpy/trimesh; no Mitsuba import).
``load_scene_recipe(path_or_name)`` loads and validates a recipe (``scenes/*.toml``).
"""

from simgen.render.scenes import custom, night_road, tunnel
from simgen.render.scenes.model import CLASS_IDS, CLASSES, EMITTER_GROUPS, SceneDescription
from simgen.render.scenes.recipe import SCENE_NAMES, load_scene_recipe, schema, validate_scene_recipe

SCENES = {"tunnel": tunnel.build, "night_road": night_road.build, "file": custom.build}


def build_scene(recipe, frame_index: int = 0, seed: int = 0,
                lateral_offset_m: float = 0.0) -> SceneDescription:
    """Build the :class:`SceneDescription` of ``recipe`` (dict or path) at ``frame_index``."""
    recipe = load_scene_recipe(recipe)
    return SCENES[recipe["scene"]](recipe, frame_index, seed, lateral_offset_m)


__all__ = [
    "CLASSES", "CLASS_IDS", "EMITTER_GROUPS", "SCENES", "SCENE_NAMES", "SceneDescription",
    "build_scene", "load_scene_recipe", "schema", "validate_scene_recipe",
]
