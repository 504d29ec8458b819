"""List or edit the DoubleBee asset's parameters through a USD override layer (the base stays untouched).

    python scripts/edit_asset.py assets/doublebee/doublebee.usda --list
    python scripts/edit_asset.py assets/doublebee/doublebee.usda --set base.physics:mass=0.30 \\
        --set left_tilt_joint.dbee:servo:kp=0.8 --out my_robot.usda

The override file sublayers the base and holds only the changed opinions; the simulator loads it like
the base (``SimConfig(asset=Path("my_robot.usda"))``). The composed stage is validated before writing.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass, field
from pathlib import Path

from dbee.asset import AssetError, list_parameters, open_stage, write_override


@dataclass(frozen=True)
class Args:
    base: Path
    edits: dict[str, str] = field(default_factory=dict)
    out: Path | None = None
    list: bool = False


def main(args: Args) -> int:
    if args.list:
        for entry in list_parameters(open_stage(args.base)):
            source = f"  (source: {entry.source})" if entry.source else ""
            print(f"{entry.prim}.{entry.attribute} = {entry.value} [{entry.unit}]  {entry.doc}{source}")
        return 0
    if not args.edits or args.out is None:
        raise AssetError("give --set PRIM_OR_NAME.ATTR=VALUE (one or more) and --out OVERRIDE.usda, or --list")
    write_override(args.base, args.edits, args.out)
    print(f"wrote {args.out} over {args.base}: " + ", ".join(f"{k}={v}" for k, v in args.edits.items()))
    return 0


def parse(argv: list[str] | None = None) -> Args:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("base", type=Path, help="base asset (.usda)")
    parser.add_argument("--list", action="store_true", help="list every parameter with value, unit and prim")
    parser.add_argument("--set", action="append", default=[], metavar="PRIM.ATTR=VALUE", help="an edit (repeatable)")
    parser.add_argument("--out", type=Path, help="override layer to write")
    ns = parser.parse_args(argv)
    edits = {}
    for item in ns.set:
        key, sep, value = item.partition("=")
        if not sep:
            parser.error(f"--set {item!r}: expected PRIM_OR_NAME.ATTR=VALUE")
        edits[key.strip()] = value.strip()
    return Args(base=ns.base, edits=edits, out=ns.out, list=ns.list)


if __name__ == "__main__":
    try:
        sys.exit(main(parse()))
    except AssetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
