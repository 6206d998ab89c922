$schema: "https://json-schema.org/draft/2020-12/schema"
description: HaveFun workflow configuration
type: object
additionalProperties: false
required: [preset, benchmark, shots]
properties:
  preset: {type: string, enum: [default, paper, test]}
  device: {type: string, pattern: "^(auto|cpu|cuda(:[0-9]+)?)$", default: auto}
  split:
    description: "the benchmark split the tables run on: eval (only the reported tables) | val (every choice of a default or a hyper-parameter; docs/DATA.md)"
    type: string
    enum: [eval, val]
    default: eval
  benchmark:
    type: object
    additionalProperties: false
    required: [body_subjects, hand_subjects, resolution]
    properties:
      body_subjects: {type: integer, minimum: 0}
      hand_subjects: {type: integer, minimum: 0}
      resolution: {type: integer, minimum: 16}
      supersample: {type: integer, minimum: 1, default: 2}
      n_eval: {type: integer, minimum: 1, default: 24}
      texture_resolution: {type: integer, minimum: 16, default: 1024}
      noise_level: {type: number, minimum: 0, default: 1.0, description: "simulated estimator noise (1: realistic estimators, docs/DATA.md; 0: exact inputs)"}
  shots:
    type: array
    minItems: 1
    items: {type: integer, minimum: 1, maximum: 8}
  baselines:
    type: array
    items: {type: string, enum: [template, static]}
    default: [template, static]
  baseline_shots:
    type: array
    items: {type: integer, minimum: 1, maximum: 8}
    default: [2, 4, 8]
  iterations:
    description: "reconstruction iterations of every run, or per kind ({body: N, hand: N}); null (or a kind left out): the preset's. The embedded default's choice is measured on val, docs/RESULTS.md"
    type: [integer, "null", object]
    minimum: 1
    properties:
      body: {type: [integer, "null"], minimum: 1}
      hand: {type: [integer, "null"], minimum: 1}
    additionalProperties: false
    default: null
  ablation_subjects:
    description: subjects per kind of the ablation tables (the first N of the comparison's)
    type: integer
    minimum: 1
    default: 1
  ablation_shots:
    description: shots of the normal/depth and the inputs ablations (the paper's 4)
    type: integer
    minimum: 1
    maximum: 8
    default: 4
  seeds:
    description: "optim.seed values of the seed table (fewer than 2: no seed table)"
    type: array
    items: {type: integer, minimum: 0}
    default: [0, 1, 2]
  seed_subjects:
    description: subjects per kind of the seed table
    type: integer
    minimum: 1
    default: 1
  seed_shots:
    description: shots of the seed table's runs
    type: array
    items: {type: integer, minimum: 1, maximum: 8}
    default: [4]
  guidance:
    type: object
    additionalProperties: false
    properties:
      backend:
        description: "none (no SDS) | own (the project's prior, trained by rule train_prior) | zero123 (a local Zero123 / Zero123-XL checkpoint folder, docs/GUIDANCE.md)"
        type: string
        enum: [none, own, zero123]
        default: none
      checkpoint:
        description: "zero123: the checkpoint folder in the diffusers layout (unet/, vae/, image_encoder/, cc_projection/, scheduler/); own: unused (the workflow trains results/prior/{kind}/prior.pt)"
        type: [string, "null"]
        default: null
    default: {backend: none}
  tables:
    type: object
    additionalProperties: false
    properties:
      comparison: {type: boolean, default: true}
      ablation_sds: {type: boolean, default: false}
      ablation_hand: {type: boolean, default: false}
      ablation_normal_depth: {type: boolean, default: false}
      sds_8shot: {type: boolean, default: false}
      ablation_inputs: {type: boolean, default: false}
      seeds: {type: boolean, default: false}
    default: {}
  animate_shots:
    description: shots of the HaveFun avatars that the animation stage drives and exports ([] = off)
    type: array
    items: {type: integer, minimum: 1, maximum: 8}
    default: [4]
  animate_subjects:
    description: subjects per kind whose avatars the animation stage drives and exports
    type: integer
    minimum: 1
    default: 1
  animate_overrides:
    description: extra Hydra overrides for the animation app (e.g. ["resolution=128"])
    type: array
    items: {type: string}
    default: []
  models:
    description: the parametric models (docs/BODY_MODELS.md); smplx / mano read the licensed files in model_dir
    type: object
    additionalProperties: false
    properties:
      body: {type: string, enum: [anny, smplx], default: anny}
      hand: {type: string, enum: [anny, mano], default: anny}
      model_dir: {type: ["string", "null"], default: null}
    default: {}
  reconstruct_overrides:
    description: extra Hydra overrides for every reconstruction (e.g. ["optim.iterations=50"])
    type: array
    items: {type: string}
    default: []
  photos:
    description: a user's album for the `photos` target (docs/PHOTOS.md)
    type: object
    additionalProperties: false
    required: [dir, kind]
    properties:
      dir: {type: string, minLength: 1, description: "folder of .jpg/.jpeg/.png photos"}
      kind: {type: string, enum: [body, hand]}
      name: {type: string, pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$", description: "album name (default: the folder name)"}
      shots: {type: integer, minimum: 1, maximum: 8, default: 4, description: "photos the reconstruction uses (the first N good ones)"}
      resolution: {type: integer, minimum: 32, default: 512}
      fov_deg: {type: number, exclusiveMinimum: 1, exclusiveMaximum: 170, description: "vertical field of view, overrides EXIF"}
      height_m: {type: number, exclusiveMinimum: 0.3, exclusiveMaximum: 2.6, description: "the person's height, fixes the scale"}
      require_full_body: {type: boolean, default: true}
      animate: {type: boolean, default: true}
      preprocess_overrides: {type: array, items: {type: string}, default: []}
      fit_overrides: {type: array, items: {type: string}, default: []}
      reconstruct_overrides: {type: array, items: {type: string}, default: []}
