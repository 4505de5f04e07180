"""Make the pictures that docs/ shows (committed on purpose).  Run: ``python docs/make_pictures.py``.

* ``docs/demo_office.png`` — ``pfslam demo`` (seed 0, ``python docs/make_pictures.py --demo-only`` for
  this one alone): the simulated 40 x 30 m office with scans and people, the grid SLAM map (30
  particles) with its trajectory against the ground truth and the odometry, the position error over
  time, and the map from the known poses.
* ``docs/maps/<site>.png`` — ``pfslam map`` of every semi-real site (and Killian's reference-free log
  is left out: it has no reference poses) from its reference poses.
* ``docs/gridslam/killian_backend.png`` — ``python docs/make_pictures.py --killian-backend`` for this one
  alone (about 2 minutes): ``pfslam slam grid killian --seed 1 --backend graph``, and ``pfslam map`` of
  the log from the RBPF's trajectory and from the back end's, side by side with their relation errors.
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


def killian_backend(tmp: Path) -> None:
    """The Killian maps of the RBPF (seed 1) and of the RBPF followed by the graph back end."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    from pfslam.cli.main import main as cli
    from pfslam.datasets import read_relations, read_tum, registry
    from pfslam.eval import relation_error

    run = tmp / "killian"
    cli(["slam", "grid", "killian", "--seed", "1", "--backend", "graph", "--out", str(run), "--quiet"])
    rels = read_relations(registry.dataset_paths("killian", None)["relations"])
    fig, axes = plt.subplots(1, 2, figsize=(14, 7.5))
    for ax, name, label in zip(
        axes, ["trajectory", "trajectory_graph"], ["RBPF alone", "RBPF + graph back end"]
    ):
        t, poses = read_tum(run / f"{name}.tum")
        e = relation_error(t, poses, rels).summary()
        cli(["map", "killian", "--poses", str(run / f"{name}.tum"), "--out", str(tmp / name), "--quiet"])
        ax.imshow(Image.open(tmp / name / "map.png").convert("L"), cmap="gray")
        ax.set_title(
            f"{label}: {e['trans_mean']:.3f} m mean, max {e['trans_max']:.2f} m, {e['rot_mean_deg']:.2f} deg"
        )
        ax.axis("off")
    fig.suptitle(
        "MIT Killian Court, seed 1: maps from each trajectory (relation errors of the 658 relations)"
    )
    fig.tight_layout()
    fig.savefig(tmp / "killian_backend.png", dpi=90)
    plt.close(fig)
    shrink(tmp / "killian_backend.png", HERE / "gridslam" / "killian_backend.png", max_side=1400, colors=32)
    print("docs/gridslam/killian_backend.png")


def main() -> int:
    from pfslam.cli.main import main as cli

    if "--killian-backend" in sys.argv:
        with tempfile.TemporaryDirectory() as tmp:
            killian_backend(Path(tmp))
        return 0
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
