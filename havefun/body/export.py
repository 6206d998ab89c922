"""Export the Anny body/hand assets: ``python -m havefun.body.export [--kind body|hand|all]``.

Builds Anny (slow the first time: ~1 min per model and ~1.5 GB in ``ANNY_CACHE_DIR``), writes the
compact assets to ``--cache-dir`` (default ``$HAVEFUN_CACHE_DIR`` or ``~/.cache/havefun``) and
prints where and how long it took. One build at a time per cache folder: a second process (another
export, or a workflow job that needs the asset) waits for the lock and then finds the asset written.
While a build runs, a line every ``--every`` seconds gives the elapsed time and an estimate of the
time left.
"""

from __future__ import annotations

import argparse
import sys

from havefun.body.anny_model import KINDS, AssetError, asset_path, build_and_save, build_lock, load_asset

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m havefun.body.export", description=__doc__.splitlines()[0])
    parser.add_argument("--kind", choices=[*KINDS, "all"], default="all", help="which model to export (default: all)")
    parser.add_argument("--cache-dir", default=None, help="asset directory (default: $HAVEFUN_CACHE_DIR or ~/.cache/havefun)")
    parser.add_argument("--force", action="store_true", help="rebuild even if a valid asset exists")
    parser.add_argument("--every", type=float, default=15.0, help="seconds between progress lines (default 15)")
    args = parser.parse_args(argv)
    kinds = list(KINDS) if args.kind == "all" else [args.kind]
    for kind in kinds:
        path = asset_path(kind, args.cache_dir)
        with build_lock(args.cache_dir, f"building the Anny {kind} asset"):
            if not args.force:
                try:  # checked under the lock: another process may just have written it
                    load_asset(path, kind)
                    print(f"{kind}: up to date at {path} ({path.stat().st_size / 2**20:.1f} MiB); --force rebuilds it")
                    continue
                except AssetError as exc:  # missing / stale / corrupt
                    print(f"{kind}: {exc}; exporting")
            build_and_save(kind, args.cache_dir, every=args.every, stream=sys.stdout)
        print(f"{kind}: wrote {path} ({path.stat().st_size / 2**20:.1f} MiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
