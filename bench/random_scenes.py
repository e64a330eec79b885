"""Write random walled scenes (``simbackend.randomscenes``) as scene files::

    .venv/bin/python -m bench.random_scenes --count 8 --seed 1 --out /tmp/rand
    .venv/bin/snake-sim suite --jobs 2 /tmp/rand/*.toml

The same ``--seed`` writes the same scenes. Not part of the test command: a mission takes
minutes. ``snake-sim sweep`` runs such scenes by seed without writing them first.
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

from simbackend.randomscenes import generate, to_toml
from simbackend.scenes import parse_scene


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    for table, scene in generate(args.seed, args.count):
        text = to_toml(table)
        assert parse_scene(tomllib.loads(text), scene.name) == scene  # the file says what we drew
        path = args.out / f"{scene.name}.toml"
        path.write_text(text, encoding="utf-8")
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
