"""Per-world terrain tiles (the stair task's "per_world_grid" layout): each world holds one tile's boxes as static
shapes of its own, rewritten to its level's tile at each episode start. Pure Warp. One thread per (world, box)."""

import warp as wp


@wp.kernel
def place_world_tiles(
    mask: wp.array(dtype=bool),
    level: wp.array(dtype=int),
    variation: wp.array(dtype=int),
    tile_center: wp.array3d(dtype=wp.vec3),
    tile_half: wp.array3d(dtype=wp.vec3),
    world_shapes: wp.array2d(dtype=int),
    # outputs
    shape_transform: wp.array(dtype=wp.transform),
    shape_scale: wp.array(dtype=wp.vec3),
):
    """For every world with ``mask[w]``, move its box ``b`` (model shape ``world_shapes[w, b]``, static) to box ``b``
    of the tile (``level[w]``, ``variation[w]``): centre ``tile_center`` [m] and half extents ``tile_half`` [m], both
    (levels, variations, boxes), axis-aligned. The solver sees it after ``notify_model_changed(SHAPE_PROPERTIES)``."""
    w, b = wp.tid()
    if not mask[w]:
        return
    lv = level[w]
    var = variation[w]
    s = world_shapes[w, b]
    shape_transform[s] = wp.transform(tile_center[lv, var, b], wp.quat_identity())
    shape_scale[s] = tile_half[lv, var, b]
