"""Main job until the task and training exist: the DoubleBee driving, turning, tilting and hovering.

python scripts/demo.py                 # CPU, 4 worlds, 3 s; writes runs/demo/demo.png and demo.json
python scripts/demo.py --device cuda --duration 5
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

from dbee.demo import DemoConfig, run_demo


def parse(argv: list[str] | None = None) -> DemoConfig:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for f in dataclasses.fields(DemoConfig):
        kind = Path if f.type in (Path, "Path") else (str if f.name == "device" else float)
        parser.add_argument(f"--{f.name.replace('_', '-')}", type=kind, default=f.default)
    return DemoConfig(**vars(parser.parse_args(argv)))


def main(cfg: DemoConfig) -> dict:
    report = run_demo(cfg)
    print(json.dumps(report["worlds"], indent=2))
    print(f"wrote {cfg.out / 'demo.png'} and {cfg.out / 'demo.json'}")
    return report


if __name__ == "__main__":
    main(parse())
