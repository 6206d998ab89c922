"""Export the Anny body/hand assets: ``python -m havefun.body.export [--kind body|hand|all]``.

Builds Anny (slow the first time: ~1 min per model and ~1.5 GB in ``ANNY_CACHE_DIR``), writes the
compact assets to ``--cache-dir`` (default ``$HAVEFUN_CACHE_DIR`` or ``~/.cache/havefun``) and
prints where and how long it took. CI runs it once to warm the cache.
"""

from __future__ import annotations

import argparse
import sys
import time

from havefun.body.anny_model import KINDS, asset_path, build_anny, export_asset, load_asset

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m havefun.body.export", description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=[*KINDS, "all"], default="all", help="which model to export (default: all)")
    parser.add_argument("--cache-dir", default=None, help="asset directory (default: $HAVEFUN_CACHE_DIR or ~/.cache/havefun)")
    parser.add_argument("--force", action="store_true", help="rebuild even if a valid asset exists")
    args = parser.parse_args(argv)
    kinds = list(KINDS) if args.kind == "all" else [args.kind]
    for kind in kinds:
        path = asset_path(kind, args.cache_dir)
        if not args.force:
            try:
                load_asset(path, kind)
                print(f"{kind}: up to date at {path} ({path.stat().st_size / 2**20:.1f} MiB); --force rebuilds it")
                continue
            except Exception as exc:  # AssetError: missing / stale / corrupt
                print(f"{kind}: {exc}; exporting")
        t0 = time.perf_counter()
        anny_model = build_anny(kind)
        t1 = time.perf_counter()
        export_asset(kind, args.cache_dir, anny_model=anny_model)
        t2 = time.perf_counter()
        print(
            f"{kind}: wrote {path} ({path.stat().st_size / 2**20:.1f} MiB) in {t2 - t0:.1f} s "
            f"(Anny build {t1 - t0:.1f} s, export {t2 - t1:.1f} s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
