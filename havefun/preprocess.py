"""Preprocess a folder of photos (masks, keypoints, crops, cameras): a Hydra app over
:mod:`havefun.data.photos`.

``python -m havefun.preprocess photos=DIR out_dir=OUT kind=body [resolution=512] [fov_deg=50]``

Exit status 0 when at least ``min_images`` photos are usable (the failed ones are listed on stderr
and in ``OUT/preprocess.json``), 1 otherwise or on a bad input. See docs/PHOTOS.md.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, fields

from omegaconf import MISSING

from havefun.data.photos import PreprocessConfig

__all__ = ["PreprocessAppConfig", "main"]


@dataclass
class PreprocessAppConfig(PreprocessConfig):
    photos: str = MISSING  # the folder of photos
    out_dir: str = MISSING  # the preprocessed album


def run(cfg: PreprocessAppConfig):
    from havefun.data.photos import preprocess_album

    lib = PreprocessConfig(**{f.name: getattr(cfg, f.name) for f in fields(PreprocessConfig)})
    results = preprocess_album(cfg.photos, cfg.out_dir, lib)
    ok = sum(r.ok for r in results)
    print(f"preprocess: {ok} of {len(results)} photos usable -> {cfg.out_dir}")
    for r in results:
        if not r.ok:
            print(f"preprocess: FAILED {r.file}: {r.error}", file=sys.stderr)
    return results


def _register():
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="preprocess_schema", node=PreprocessAppConfig)


_register()


def main() -> None:
    import hydra
    from omegaconf import OmegaConf

    @hydra.main(version_base="1.3", config_path="../configs", config_name="preprocess")
    def _app(cfg) -> None:
        from havefun.data.mediapipe_env import MediapipeEnvError

        try:
            run(OmegaConf.to_object(cfg))
        except (ValueError, MediapipeEnvError) as e:
            print(f"preprocess: error: {e}", file=sys.stderr)
            raise SystemExit(1) from None

    _app()


if __name__ == "__main__":
    main()
