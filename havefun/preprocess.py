"""Preprocess a folder of photos (masks, keypoints, crops, cameras): a Hydra app over
:mod:`havefun.data.photos`.

``python -m havefun.preprocess photos=DIR out_dir=OUT kind=body [resolution=512] [fov_deg=50]``

Exit status 0 when at least ``min_images`` photos are usable (the failed ones are listed on stderr
and in ``OUT/preprocess.json``), 1 otherwise or on a bad input. ``OUT`` must be new, empty or a
preprocessed album (``preprocess.json``), and neither the photo folder, nor inside it, nor above it;
a failing album never replaces a good one already in ``OUT``. See docs/PHOTOS.md and
docs/RELIABILITY.md.
"""

from __future__ import annotations

import sys

from havefun.app import hydra_app
from havefun.config import PreprocessAppConfig, library_config, register_configs
from havefun.data.photos import PreprocessConfig
from havefun.data.photos.mediapipe_env import MediapipeEnvError

__all__ = ["PreprocessAppConfig", "main"]


def run(cfg: PreprocessAppConfig):
    from havefun.data.photos import preprocess_album
    from havefun.io import check_out_dir

    # the album is replaced as a whole: never over the photos, nor over a folder someone else wrote
    check_out_dir(cfg.out_dir, app="preprocess", markers=("preprocess.json",), own=("images",), inputs={"photos": cfg.photos})
    lib = library_config(cfg, PreprocessConfig)
    results = preprocess_album(cfg.photos, cfg.out_dir, lib)
    ok = sum(r.ok for r in results)
    print(f"preprocess: {ok} of {len(results)} photos usable -> {cfg.out_dir}")
    for r in results:
        if not r.ok:
            print(f"preprocess: FAILED {r.file}: {r.error}", file=sys.stderr)
    return results


@hydra_app("preprocess", register=register_configs, required=("photos", "out_dir"),
           example="photos=ALBUM out_dir=results/photos/me/preprocessed kind=body", errors=(MediapipeEnvError,))
def main(cfg: PreprocessAppConfig) -> None:
    run(cfg)


if __name__ == "__main__":
    main()
