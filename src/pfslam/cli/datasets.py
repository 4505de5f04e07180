"""``pfslam datasets``: list every dataset the registry knows, whether it is found, where, and where to
download the missing ones (``--json`` for a machine-readable list)."""

from __future__ import annotations

import json
from pathlib import Path

from .common import add_common


def register(sub) -> None:
    p = sub.add_parser("datasets", help="list the known datasets, where they are found and where to get them")
    add_common(p, out=False, seed=False)
    p.add_argument("--json", action="store_true", help="print the list as JSON")
    p.set_defaults(func=run)


def listing(data=None) -> dict:
    """``{"data_root": str | None, "datasets": [{name, kind, format, found, path, files, ...}, ...]}``."""
    from pfslam.datasets import registry

    root = registry.data_root(data)
    rows = []
    for d in registry.known_datasets():
        paths = registry.dataset_paths(d.name, data, check=False) if root is not None else {}
        main = paths.get("main")
        found = bool(main is not None and main.exists())
        files = {k: {"path": str(p), "found": p.exists()} for k, p in paths.items() if k != "main"}
        rows.append(
            {
                "name": d.name,
                "kind": d.kind,
                "format": d.format,
                "found": found and all(f["found"] for f in files.values()),
                "path": str(main) if main is not None else d.path,
                "files": files,
                "description": d.description,
                "origin": d.origin,
                "counts": dict(d.counts),
                "aliases": list(d.aliases),
            }
        )
    return {
        "data_root": str(root) if root is not None else None,
        "looked_in": [f"{p} ({how})" for p, how in registry.candidate_roots(data)],
        "datasets": rows,
    }


def run(args) -> int:
    info = listing(args.data)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    rows = info["datasets"]
    if info["data_root"] is None:
        print("data root: not found (looked in: " + "; ".join(info["looked_in"]) + ")")
    else:
        print(f"data root: {info['data_root']}")
    width = max(len(r["name"]) for r in rows)
    n_found = 0
    for r in rows:
        if r["found"]:
            n_found += 1
            print(f"  {r['name']:<{width}}  {r['kind']:<9}  found    {r['path']}")
        else:
            extra = [k for k, f in r["files"].items() if not f["found"]]
            main_found = info["data_root"] is not None and Path(r["path"]).exists()
            what = f"missing {', '.join(extra)}" if main_found else "missing"
            print(f"  {r['name']:<{width}}  {r['kind']:<9}  {what}  {r['path']}  -- download: {r['origin']}")
    print(f"{n_found} of {len(rows)} datasets found")
    return 0
