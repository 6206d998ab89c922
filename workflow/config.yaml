# The embedded default: FS-Anny eval subjects with simulated estimator inputs, the CPU preset. Meant to
# run in about 12 minutes on a 2-core CPU from a fresh clone (the one-time Anny export included); the
# composition below is what that budget buys (docs/RESULTS.md "Stage costs" has the job costs; retune
# the subject counts and shots here when a reconstruction gets cheaper).
#   tuning (every choice of a default or hyper-parameter): --configfile workflow/config.val.yaml
#   ≥ 8 subjects per kind (GPU, or a long CPU run):        --configfile workflow/config.quality.yaml
#   the paper-sized benchmark on a GPU:                    --configfile workflow/config.paper.yaml
preset: default            # Hydra preset of the reconstruction: default | paper | test
iterations: {body: 100, hand: 200}   # per kind (null: the preset's 200); chosen on val (docs/RESULTS.md, round 4): body 100 beat 200, hand 200 beat 100
device: auto               # auto | cpu | cuda
split: eval                # eval: only the reported tables | val: choosing defaults (docs/DATA.md)
benchmark:
  body_subjects: 3         # FS-Anny-Body identities of the comparison (paper: 20)
  hand_subjects: 3         # FS-Anny-Hand identities of the comparison (paper: 100)
  resolution: 128
  supersample: 2
  n_eval: 24
  texture_resolution: 512
  noise_level: 1.0         # simulated estimator inputs at realistic levels (docs/DATA.md); 0 = exact inputs
models:                    # the parametric models (docs/BODY_MODELS.md)
  body: anny               # anny | smplx (the licensed SMPL-X files in model_dir)
  hand: anny               # anny | mano (the licensed MANO files in model_dir)
  model_dir: null          # folder with SMPLX_<GENDER>.npz|pkl / MANO_<SIDE>.pkl (null: $HAVEFUN_MODEL_DIR)
shots: [4]                 # HaveFun in the comparison, on every subject (2 and 8 shots: config.quality.yaml)
baselines: [template]      # the fitted template, textured by the same field (static: config.quality.yaml)
baseline_shots: [4]        # shots at which the baselines run (paper-style comparison: all shots)
ablation_subjects: 1       # subjects per kind of the ablation tables (the first of the comparison's)
ablation_shots: 4          # the normal/depth and the inputs (oracle) ablations
seeds: [0, 1, 2]           # the seed table: optim.seed values, on seed_subjects subjects per kind
seed_subjects: 1
seed_shots: [4]
animate_shots: [4]         # drive and export the 4-shot HaveFun avatars ...
animate_subjects: 1        # ... of the first subject per kind
animate_overrides: ["resolution=128", "frame_step=2", "turntable_frames=36"]
guidance:
  backend: none            # none | own (train the project's prior on the prior split) | zero123 (+ checkpoint: FOLDER)
tables:
  comparison: true
  ablation_sds: false      # need guidance.backend: own
  ablation_hand: false
  ablation_normal_depth: true
  ablation_inputs: true
  seeds: true
  sds_8shot: false
