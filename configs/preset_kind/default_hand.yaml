# @package _global_
# The CPU default's hand (issue 18, chosen on val: docs/RESULTS.md, "Antialiasing that reaches the outline" and
# "The capped wrist, and a hand that keeps its template's shape").
# Round 3: since the rasterizer's antialiasing reaches the outline of the DMTet's sub-pixel triangles (ac508bb), the
# mask term moves the surface with its full silhouette gradient, and at the paper's weight (2) it fits the estimated
# masks' boundary error: val masked PSNR 21.75 (mask 2) -> 22.43 dB (0.25), better on 3 of 3 subjects.
# Round 4: FS-Anny-Hand's template is nearly its true surface, and every geometry update fitted the photos' noise
# (the geometry frozen at its initial fit scored best on val). The grid's displacement is not trained (lr_deform 0)
# and the SDF residual prior is 100 (was 10): val masked PSNR 22.49 -> 23.00 dB with the capped wrist, better on 3 of 3.
# Round 5: the texture smoothness term's radius 0.125 grid cells (was 0.5, ~2.5 mm on the hand's 48-cell grid, wider
# than a nail): val masked PSNR at the workflow's 200 iterations 23.49 -> 23.97 dB, better on 3 of 3; the body keeps 0.5.
# Round 10 ("... the hand's perceptual term"): LPIPS on two photos a step (the CPU preset's 1): val masked PSNR at
# 4 / 8 photos 24.79 -> 25.04 / 24.66 -> 25.34 dB, better on 6 of 6 at each, so 8 photos no longer fall below 4;
# 2 photos 24.40 -> 24.51 (about +20 % CPU a step at 4 photos). Round 11, a second seed: 24.73 -> 24.96 (5 of 6) at 4
# photos, 24.61 -> 25.33 (6 of 6) at 8.
# Round 11 ("... the hand's colours up to the outline"): colours compared up to the estimated outline (rgb_band 0, as
# the body since round 7; the preset's 1): a finger tip is 3-4 pixels wide at 128², and the band left most nails out.
# Val LPIPS at 2 / 4 / 8 photos 0.0173 -> 0.0165 / 0.0158 -> 0.0151 (seed 1: 0.0160 -> 0.0156) / 0.0150 -> 0.0143,
# masked PSNR +0.09 / +0.02 (-0.01) / +0.06 dB; `template` gains as much at 4 photos (LPIPS 0.0129 -> 0.0120).
# The paper preset keeps the paper's weights (configs/subject/hand.yaml).
loss:
  rgb_band: 0
  perceptual_images: 2
  mask: 0.25
  sdf_residual: 100.0
  tex_smooth_radius: 0.125
optim:
  lr_deform: 0.0
