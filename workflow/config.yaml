# The embedded default: one body and one hand subject of FS-Anny, the CPU preset.
# For the paper-sized benchmark on a GPU: --configfile workflow/config.paper.yaml
preset: default            # Hydra preset of the reconstruction: default | paper | test
device: auto               # auto | cpu | cuda
benchmark:
  body_subjects: 1         # FS-Anny-Body evaluation identities (paper: 20)
  hand_subjects: 1         # FS-Anny-Hand evaluation identities (paper: 100)
  resolution: 128
  supersample: 2
  n_eval: 24
  texture_resolution: 512
  noise_level: 0.0         # simulated estimator noise (0 = exact inputs)
models:                    # the parametric models (docs/BODY_MODELS.md)
  body: anny               # anny | smplx (the licensed SMPL-X files in model_dir)
  hand: anny               # anny | mano (the licensed MANO files in model_dir)
  model_dir: null          # folder with SMPLX_<GENDER>.npz|pkl / MANO_<SIDE>.pkl (null: $HAVEFUN_MODEL_DIR)
shots: [2, 4, 8]
baselines: [template, static]
baseline_shots: [4]        # shots at which the baselines run (paper-style comparison: all shots)
animate_shots: [4]         # drive and export the 4-shot HaveFun avatars
animate_overrides: ["resolution=128", "frame_step=2", "turntable_frames=36"]
guidance:
  backend: none            # none | own (train the project's prior on the prior split) | zero123 (+ checkpoint: FOLDER)
tables:
  comparison: true
  ablation_sds: false      # need guidance.backend: own
  ablation_hand: false
  ablation_normal_depth: true
  sds_8shot: false
