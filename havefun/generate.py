"""Generate one FS-Anny benchmark subject: a Hydra app over :mod:`havefun.data.benchmark`.

``python -m havefun.generate kind=body split=eval index=0 out_dir=results/benchmark/body_eval_000``

``body_model=smplx`` / ``hand_model=mano`` (with ``model_dir=``) build the subject from the licensed
SMPL-X / MANO model instead (same protocol; its parameters are then for that model).

``out_dir`` must be new, empty or a subject folder (``subject.json``) that it then replaces
(``overwrite=false`` refuses even that); it is written atomically, so a failed run leaves an earlier
subject there as it was (docs/RELIABILITY.md).

(``python -m havefun.data.benchmark`` generates whole splits from the command line.)
"""

from __future__ import annotations

from havefun.app import hydra_app
from havefun.body import ModelFileError
from havefun.config import GenerateConfig, register_configs

__all__ = ["GenerateConfig", "main"]


def generate(cfg: GenerateConfig):
    from havefun.body import load_model
    from havefun.config import check_model_choice, model_kwargs
    from havefun.data.benchmark import BenchmarkConfig, NoiseConfig, generate_subject, subject_name, subject_seed

    from havefun.io import check_out_dir

    problems = check_model_choice(cfg.body_model, cfg.hand_model, cfg.model_options)
    if problems:
        raise ValueError("invalid generate config: " + "; ".join(problems))
    # a subject is replaced as a whole: only one this app wrote (subject.json), never someone else's folder
    check_out_dir(cfg.out_dir, app="generate", markers=("subject.json",), inputs={"model_dir": cfg.model_dir})
    model = load_model(cfg.kind, **model_kwargs(cfg.kind, cfg.body_model, cfg.hand_model, cfg.model_dir, cfg.model_options))

    bcfg = BenchmarkConfig(kind=cfg.kind, resolution=cfg.resolution, supersample=cfg.supersample, n_eval=cfg.n_eval,
                           texture_resolution=cfg.texture_resolution, shading=cfg.shading, noise=NoiseConfig(level=cfg.noise_level))
    name = subject_name(cfg.kind, cfg.split, cfg.index)
    return generate_subject(model, cfg.kind, subject_seed(cfg.split, cfg.index), cfg.out_dir, bcfg, name=name, overwrite=cfg.overwrite)


@hydra_app("generate", register=register_configs, required=("kind", "out_dir"),
           example="kind=body split=eval index=0 out_dir=results/benchmark/body_eval_000", errors=(ModelFileError,))
def main(cfg: GenerateConfig) -> None:
    print(generate(cfg))


if __name__ == "__main__":
    main()
