"""The named training recipes (dbee.learning.recipes) through train.py's parser: ``default`` is today's defaults
exactly, each recipe is its flags, the flags given beside a recipe override it, gpu_jobs.sh's PAIRED_RECIPE and
the ``paired_gains`` recipe are the same arguments, and the recipe's name is what the run records."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from dbee.tasks import train

from dbee.learning.recipes import RECIPES, recipe
from dbee.learning.resume import plain_arguments

REPO = Path(__file__).resolve().parents[2]


def same_arguments(a: train.Args, b: train.Args) -> dict:
    """The fields in which ``a`` and ``b`` differ as the run records them (plain data: a tuple and a list of the
    same values are the same), bar the recipe's name."""
    x, y = plain_arguments(a), plain_arguments(b)
    return {name: (x[name], y[name]) for name in x if name != "recipe" and x[name] != y[name]}


def test_default_recipe_is_todays_defaults():
    assert dict(RECIPES["default"].settings) == {}
    chosen, plain = train.parse(["--recipe", "default"]), train.parse([])
    assert same_arguments(chosen, plain) == {} and same_arguments(plain, train.Args()) == {}
    assert chosen.recipe == plain.recipe == train.Args().recipe == "default"


@pytest.mark.parametrize("name", list(RECIPES))
def test_a_recipe_is_its_flags(name):
    assert same_arguments(train.parse(["--recipe", name]), train.parse(recipe(name).flags())) == {}


def test_flags_override_a_recipe_and_the_run_records_its_name():
    args = train.parse(["--recipe", "paired_gains", "--checkpoint-every", "10", "--energy-weight", "2.0"])
    assert args.algo == "refine" and args.refine_parameters == "paired_gains" and args.checkpoint_every == 10
    assert args.energy_weight == 2.0 and args.recipe == "paired_gains"
    assert plain_arguments(args)["recipe"] == "paired_gains"  # what config.json's config.arguments holds
    assert {"recipe", "algo", "target_term"} <= set(args.given)  # a resume refuses a recipe other than the run's


def test_paired_gains_is_gpu_jobs_paired_recipe():
    """tools/gpu/gpu_jobs.sh passes PAIRED_RECIPE (commas for spaces) after refine_run's --algo refine."""
    text = (REPO / "tools" / "gpu" / "gpu_jobs.sh").read_text()
    flags = re.search(r'^PAIRED_RECIPE="([^"]+)"', text, re.M).group(1).split(",")
    assert same_arguments(train.parse(["--recipe", "paired_gains"]), train.parse(["--algo", "refine", *flags])) == {}


def test_ppo_gpu_is_the_robot_jobs_ppo_flags():
    """The `robot` job's training line of tools/gpu/gpu_jobs.sh, less its per-call --time-budget and --actuation."""
    text = (REPO / "tools" / "gpu" / "gpu_jobs.sh").read_text()
    job = text[text.index("\nrobot)") : text.index("\nrobotbench)")]
    words = re.search(r"python scripts/train.py (.*?) --out", job.replace("\\\n", " ")).group(1).split()
    per_call = {i for i, w in enumerate(words) if w in ("--time-budget", "--actuation")}
    line = [w for i, w in enumerate(words) if i not in per_call and i - 1 not in per_call]
    assert line[:2] == ["--device", "cuda"] and "--checkpoint-every" in line
    assert same_arguments(train.parse(["--recipe", "ppo_gpu"]), train.parse(line)) == {}


def test_unknown_recipe_is_refused(capsys):
    with pytest.raises(SystemExit):
        train.parse(["--recipe", "nope"])
    assert "invalid choice" in capsys.readouterr().err
