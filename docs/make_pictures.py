"""Make the pictures that docs/ shows (committed on purpose).  Run: ``python docs/make_pictures.py``.

* ``docs/demo_office.png`` — ``pfslam demo`` (seed 0, ``python docs/make_pictures.py --demo-only`` for
  this one alone): the simulated 40 x 30 m office with scans and people, the grid SLAM map (30
  particles) with its trajectory against the ground truth and the odometry, the position error over
  time, and the map from the known poses.
* ``docs/maps/<site>.png`` — ``pfslam map`` of every semi-real site (and Killian's reference-free log
  is left out: it has no reference poses) from its reference poses.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def shrink(src: Path, dst: Path, max_side: int = 1000, colors: int = 64) -> None:
    """Copy a picture at most ``max_side`` pixels on a side, palette-quantized (small files for git)."""
    from PIL import Image

    im = Image.open(src).convert("RGB")
    im.thumbnail((max_side, max_side), Image.Resampling.LANCZOS)
    im.quantize(colors=colors).save(dst, optimize=True)


def main() -> int:
    from pfslam.cli.main import main as cli

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "demo"
        cli(["demo", "--out", str(out), "--quiet"])
        shrink(out / "demo.png", HERE / "demo_office.png", max_side=1400, colors=128)
        if "--demo-only" in sys.argv:
            return 0
        from pfslam.datasets.laserlogs import semi_real

        (HERE / "maps").mkdir(exist_ok=True)
        for name, site in [
            ("intel", "intel"),
            ("aces", "aces"),
            ("fr079", "freiburg-079"),
            ("fr101", "freiburg-101"),
            ("fr-campus", "freiburg-campus"),
            ("inf-corridor", "infinite-corridor"),
        ]:
            paths = semi_real(name)
            o = Path(tmp) / name
            cli(
                [
                    "map",
                    str(paths.log),
                    "--poses",
                    str(paths.reference),
                    "--out",
                    str(o),
                    "--quiet",
                    "--max-insert-range",
                    "5",
                ]
            )
            shrink(o / "map.png", HERE / "maps" / f"{name}.png")
            print(f"{site}: docs/maps/{name}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
