# @package _global_
# The embedded CPU default: small images, a small grid and texture table; about a minute a subject on 2 cores.
data:
  resolution: 128
model:
  grid: "48"
  grid_shape: box
  texture:
    log2_hashmap_size: 16
loss:
  crop_resolution: 64
  # Eq. 10's LPIPS-VGG16 on one view and one crop per step, in turn, at 64² (views area-downsampled from 128²):
  # the term on every view and crop at its size costs ~1.5 s a body step on one CPU core, this ~0.2 s (+70 % a step;
  # 1 - SSIM: perceptual_kind=ssim; docs/METRICS.md)
  perceptual_kind: lpips_vgg
  perceptual_resolution: 64
  perceptual_images: 1
optim:
  checkpoint_every: 100
  # 200 iterations (both kinds): ~100 s of CPU for the 4-shot body, ~65 s for the hand with the LPIPS-VGG perceptual
  # loss. The workflow's embedded default runs the body at 100 and the hand at 200 (workflow/config.yaml `iterations`,
  # chosen on val with the simulated estimator inputs, docs/RESULTS.md "Iterations re-checked"): the body's longer run
  # fits the few noisy views harder (LPIPS 0.038 at 100, 0.044 at 200); the hand, whose geometry barely moves, gains
  # 0.5 dB from 100 to 200.
  iterations: 200
