"""The DoubleBee USD asset, one module per job: :mod:`~dbee.asset.schema` (its prims and ``dbee:*`` attributes),
:mod:`~dbee.asset.authoring` (the asset from the description), :mod:`~dbee.asset.reading` (a stage's parameters),
:mod:`~dbee.asset.editing` (listing, override layers) and :mod:`~dbee.asset.validation`. ``from dbee.asset import X``
gives every public name of them (until 2026-12-25 this was one module, ``dbee/asset.py``).

UsdPhysics carries bodies, mass properties, colliders, joints, limits and the friction material; what it
has no schema for lives as ``dbee:*`` custom attributes on the prim it belongs to, each documented with
its unit (:data:`ATTRIBUTES`). Newton reads the physics; :func:`load_robot_params` reads the rest from
the same composed stage, so a user's override layer changes both.
"""

from __future__ import annotations

from dbee.asset.authoring import (
    author_asset,
    parts_mass_properties,
)
from dbee.asset.editing import (
    ParameterEntry,
    list_parameters,
    resolve_prim,
    write_override,
)
from dbee.asset.reading import (
    RobotHeights,
    RobotParams,
    load_robot_params,
    open_stage,
    robot_heights,
)
from dbee.asset.schema import (
    ATTRIBUTES,
    BODIES,
    JOINTS,
    OPTIONAL_ATTRIBUTES,
    ROOT,
    SIDES,
    AssetError,
    AttributeSpec,
)
from dbee.asset.validation import (
    validate_stage,
)

__all__ = [
    "ATTRIBUTES",
    "AssetError",
    "AttributeSpec",
    "BODIES",
    "JOINTS",
    "OPTIONAL_ATTRIBUTES",
    "ParameterEntry",
    "ROOT",
    "RobotHeights",
    "RobotParams",
    "SIDES",
    "author_asset",
    "list_parameters",
    "load_robot_params",
    "open_stage",
    "parts_mass_properties",
    "resolve_prim",
    "robot_heights",
    "validate_stage",
    "write_override",
]
