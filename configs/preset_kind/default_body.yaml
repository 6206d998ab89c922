# @package _global_
# The CPU default's body (issue 18, round 3, chosen on val: docs/RESULTS.md, "Antialiasing that reaches the outline").
# With the full silhouette gradient (ac508bb) the mask term at the paper's weight broke the thin forearms and hands
# into pieces (4 components, 1.7 % loose faces on val). Mask 0.5, the SDF residual prior 10 (the hand's) and the
# Laplacian normal term 1 (the hand's λ_lap) keep them whole: val masked PSNR 14.38 -> 14.59 dB, PSNR 22.68 -> 24.01,
# LPIPS 0.059 -> 0.038, Chamfer 1.21 -> 1.00 cm, 1.3 components. The paper preset keeps the paper's body losses
# (configs/subject/body.yaml: no Laplacian term).
# Round 7 ("The body's head and hand crops"): the crops' terms at 0.3 of a view's (was 1). The CPU default's 64² crops
# are cut from 128² images: a hand's box is 11-17 source pixels wide, upsampled ~4x, and each of its pixels weighs
# ~70x as much in its crop as in the view (the head's ~40x); at weight 1 they swell the forearms and hands into blobs.
# Val LPIPS 0.058 / 0.038 / 0.036 -> 0.053 / 0.037 / 0.033 at 2 / 4 / 8 shots, masked PSNR +0.19 / +0.06 / -0.06 dB.
# Real photos are preprocessed at 512² (docs/PHOTOS.md), so their crops carry detail the views do not: not measured.
# Round 7 too: colours compared up to the estimated outline (rgb_band 0, was 1; the hand keeps 1, where 0 loses 0.08 dB):
# on top of the crop weight, val masked PSNR 13.37 / 14.65 / 15.45 -> 13.42 / 14.82 / 15.51 dB, LPIPS 0.053 / 0.037 /
# 0.033 -> 0.051 / 0.036 / 0.032 at 2 / 4 / 8 shots.
# Round 8 ("The SDF prior by the number of photos"): the SDF residual prior x 10 at 2 views (100; x 1 from 4 views on,
# log-log between: 26 at 3). On six val bodies at 2 views: LPIPS 0.0476 -> 0.0411 (the template's 0.0359), masked PSNR
# 14.37 -> 14.35 dB, Chamfer 1.02 -> 1.00 cm. A weaker prior at 8 views (x 0.3, x 0.1) gains masked PSNR but loses LPIPS.
# Round 9 ("The hand's SDF prior by the number of photos, and the body's crops at 2 photos"): the crops at 0.1 at 2 views
# (x 1/3; 0.3 from 4 views on, where round 7 found 0.1 worse; log-log between: 0.19 at 3). On six val bodies at 2 views,
# two seeds: LPIPS 0.0408 -> 0.0394 (better on 11 of 12 subject runs; the template's 0.0364), masked PSNR level.
# Round 11 ("A finer grid at 2 photos, in one piece"): 64 cells at 2 photos (model.grid_shots; 48 from 3 photos on,
# where 64 loses), and every extraction with the inside regions not joined to the largest dropped (model.drop_islands:
# the finger-tip blobs 64 cells half resolve). On six val bodies at 2 photos, two seeds: LPIPS 0.0398 / 0.0390 ->
# 0.0380 / 0.0373 (the template's 0.0364), masked PSNR level, one component on all 12 runs.
model:
  grid_shots: ["64", "48", "48"]
  drop_islands: true
loss:
  mask: 0.5
  sdf_residual: 10.0
  sdf_residual_shot_factors: [10.0, 1.0, 1.0]
  lap: 1.0
  crop_weight: 0.3
  crop_weight_shot_factors: [0.33333, 1.0, 1.0]
  rgb_band: 0
