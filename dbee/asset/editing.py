"""Listing and editing an asset's parameters (``scripts/edit_asset.py``): :func:`list_parameters` and
:func:`write_override`, an override layer that sublayers the base and is validated before it is written."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from pxr import Sdf, Usd

from dbee.asset.reading import open_stage
from dbee.asset.schema import OPTIONAL_ATTRIBUTES, ROOT, AssetError, _prim
from dbee.asset.validation import validate_stage
from dbee.atomic import write_text_atomic


@dataclass(frozen=True)
class ParameterEntry:
    """One editable parameter as listed by ``edit_asset.py --list``."""

    prim: str
    attribute: str
    value: object
    unit: str
    doc: str
    source: str = ""  # where the value comes from (paper, reference implementation, data, or an assumption)


_PHYSICS_UNITS = {
    "physics:mass": "kg",
    "physics:centerOfMass": "m",
    "physics:diagonalInertia": "kg*m^2",
    "physics:lowerLimit": "deg",
    "physics:upperLimit": "deg",
    "physics:staticFriction": "-",
    "physics:dynamicFriction": "-",
    "physics:restitution": "-",
    "radius": "m",
    "height": "m",
    "size": "m",
    "newton:contactStiffness": "N/m",
    "newton:contactDamping": "N*s/m",
    "newton:contactFrictionGain": "N*s/m",
}


def list_parameters(stage: Usd.Stage) -> list[ParameterEntry]:
    """Every physical parameter of the asset: dbee attributes and the UsdPhysics/geometry values."""
    entries = []
    for prim in stage.Traverse():
        for attr in prim.GetAttributes():
            name = attr.GetName()
            if not attr.HasAuthoredValue():
                continue
            if name.startswith("dbee:"):
                unit = attr.GetCustomDataByKey("unit") or "?"
                doc = attr.GetDocumentation()
            elif name in _PHYSICS_UNITS:
                unit, doc = _PHYSICS_UNITS[name], ""
            else:
                continue
            value = attr.Get()
            if hasattr(value, "__len__") and not isinstance(value, str):
                value = tuple(round(float(v), 12) for v in value)
            source = attr.GetCustomDataByKey("source") or ""
            entries.append(ParameterEntry(str(prim.GetPath()), name, value, unit, doc, source))
    return entries


def resolve_prim(stage: Usd.Stage, prim_or_name: str) -> Usd.Prim:
    """A prim by absolute path, by path below the default prim, or by a unique prim name."""
    if prim_or_name.startswith("/"):
        return _prim(stage, prim_or_name)
    candidate = stage.GetPrimAtPath(f"{ROOT}/{prim_or_name}")
    if candidate:
        return candidate
    matches = [p for p in stage.Traverse() if p.GetName() == prim_or_name]
    if len(matches) != 1:
        where = ", ".join(str(p.GetPath()) for p in matches) or "none"
        raise AssetError(f"prim name {prim_or_name!r} matches {len(matches)} prims ({where}); use a full path")
    return matches[0]


def _parse_value(attr: Usd.Attribute, text: str):
    type_name = attr.GetTypeName()
    scalar = type_name.scalarType
    if type_name.isArray or str(type_name).startswith(("double2", "double3", "float2", "float3")):
        items = [float(v) for v in text.replace("(", "").replace(")", "").replace("[", "").replace("]", "").split(",")]
        if type_name.isArray:
            return items
        return type_name.type.pythonClass(*items)
    if scalar == Sdf.ValueTypeNames.Int:
        return int(text)
    if scalar == Sdf.ValueTypeNames.String:
        return text
    if scalar == Sdf.ValueTypeNames.Bool:
        word = text.strip().lower()
        if word not in ("1", "true", "yes", "on", "0", "false", "no", "off"):
            raise ValueError(f"{text!r} is not a boolean (true/false, 1/0, yes/no, on/off)")
        return word in ("1", "true", "yes", "on")
    return float(text)


def write_override(base_path: str | Path, edits: dict[str, str], out_path: str | Path) -> Usd.Stage:
    """Write ``edits`` (``PRIM_OR_NAME.ATTR`` -> value text) as an override layer over ``base_path``.

    The base file is not touched: ``out_path`` sublayers it and holds only ``over`` opinions. The
    composed result is validated before the layer is saved, so a bad edit never reaches disk.
    """
    base_path, out_path = Path(base_path).resolve(), Path(out_path).resolve()
    if out_path == base_path:
        raise AssetError(f"--out {out_path} is the base asset itself: an override must sublayer the base, not replace "
                         "it; write it to another file (e.g. my_robot.usda)")  # fmt: skip
    if out_path.is_dir():
        raise AssetError(f"--out {out_path} is a folder; give the override's file name, e.g. {out_path}/my_robot.usda")
    if not out_path.parent.is_dir():
        raise AssetError(f"--out {out_path}: folder {out_path.parent} does not exist; create it first")
    base = open_stage(base_path)
    layer = Sdf.Layer.CreateAnonymous(".usda")
    layer.subLayerPaths.append(str(base_path))
    stage = Usd.Stage.Open(layer)
    stage.SetEditTarget(Usd.EditTarget(layer))
    # Stage metadata is read from the root layer only: without the base's up axis a Z-up asset loads as
    # Y-up (Newton then turns the robot 90 degrees about x); units and the default prim likewise.
    for key in ("upAxis", "metersPerUnit", "kilogramsPerUnit"):
        if base.HasAuthoredMetadata(key):
            stage.SetMetadata(key, base.GetMetadata(key))
    if base.GetRootLayer().defaultPrim:
        layer.defaultPrim = base.GetRootLayer().defaultPrim
    for key, text in edits.items():
        prim_part, sep, attr_name = key.rpartition(".")
        if not sep or not prim_part or not attr_name:
            raise AssetError(f"bad edit {key!r}: expected PRIM_OR_NAME.ATTRIBUTE=VALUE, e.g. base.physics:mass=0.3")
        prim = resolve_prim(stage, prim_part)
        attr = prim.GetAttribute(attr_name)
        optional = {spec.name: spec for spec, _ in OPTIONAL_ATTRIBUTES}
        if not attr and attr_name in optional:  # an effect the base asset leaves off: author it on this layer
            spec = optional[attr_name]
            attr = prim.CreateAttribute(spec.name, getattr(Sdf.ValueTypeNames, spec.type_name), custom=True)
            attr.SetDocumentation(f"[{spec.unit}] {spec.doc}")
            attr.SetCustomDataByKey("unit", spec.unit)
        if not attr:
            raise AssetError(f"{prim.GetPath()} has no attribute {attr_name}; list them with edit_asset.py --list")
        try:
            value = _parse_value(attr, text)
        except (TypeError, ValueError) as exc:
            raise AssetError(f"{prim.GetPath()}.{attr_name}: cannot parse {text!r} as {attr.GetTypeName()}") from exc
        attr.Set(value)
    validate_stage(stage)
    # The written layer points at the base by a path relative to itself, so the pair can be moved together.
    written = Sdf.Layer.CreateAnonymous(".usda")
    written.TransferContent(layer)  # a copy no stage composes, so the relative path is not resolved here
    written.subLayerPaths[0] = os.path.relpath(base_path, out_path.parent)
    text = written.ExportToString()
    write_text_atomic(out_path, text)
    return open_stage(out_path)
