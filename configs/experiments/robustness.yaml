# Issue 13: robustness of SPJASM, SPJESM, ESM and MESM to depth, intrinsics, hand-eye, latency and noise errors.
#   spjctl batch configs/experiments/robustness.yaml     (1552 episodes -> out/robustness/)
# Generated (seeds 0-19 for the seeded errors); the summary is made by docs/robustness_summary.py.
name: robustness
title: 'Robustness (issue 13): SPJASM, SPJESM, ESM, MESM at 140 and 180 deg under depth, calibration, hand-eye, latency and
  noise errors'
description: 'Simulated Viper850, analytic camera, saturated at 0.7 rad/s, 1500-iteration budget, convergence |e|_2 < 1e-5

  (or settled at the noise floor with pixel noise, loop.settle_*). Errors: drivers/inject.py. Deterministic errors

  (depth, focal, latency) run once: their runs do not depend on the seed. Seeded errors (hand-eye axis and

  direction, pixel noise) run seeds 0-19. Summary table in docs/RESULTS.md (''Robustness'').'
base:
  loop:
    max_iterations: 1500
grid:
  scenario.roll_deg:
  - 140
  - 180
cases:
- name: none
  set: {}
  id: none
- name: depth x0.5
  set:
    inject.depth_scale: 0.5
  id: depth_x0p5
- name: depth x0.8
  set:
    inject.depth_scale: 0.8
  id: depth_x0p8
- name: depth x1.5
  set:
    inject.depth_scale: 1.5
  id: depth_x1p5
- name: depth desired
  set:
    camera.depth: desired
  id: depth_desired
- name: focal -20%
  set:
    inject.fx: -0.2
    inject.fy: -0.2
  id: focal_m20pct
- name: focal -10%
  set:
    inject.fx: -0.1
    inject.fy: -0.1
  id: focal_m10pct
- name: focal -5%
  set:
    inject.fx: -0.05
    inject.fy: -0.05
  id: focal_m5pct
- name: focal +5%
  set:
    inject.fx: 0.05
    inject.fy: 0.05
  id: focal_p5pct
- name: focal +10%
  set:
    inject.fx: 0.1
    inject.fy: 0.1
  id: focal_p10pct
- name: focal +20%
  set:
    inject.fx: 0.2
    inject.fy: 0.2
  id: focal_p20pct
- name: latency 1
  set:
    inject.latency_frames: 1
  id: latency_1
- name: latency 2
  set:
    inject.latency_frames: 2
  id: latency_2
- name: latency 4
  set:
    inject.latency_frames: 4
  id: latency_4
- name: 'eMc 1 deg #0'
  id: emcr1_s0
  set:
    inject.eMc_rot_deg: 1
    seed: 0
- name: 'eMc 1 deg #1'
  id: emcr1_s1
  set:
    inject.eMc_rot_deg: 1
    seed: 1
- name: 'eMc 1 deg #2'
  id: emcr1_s2
  set:
    inject.eMc_rot_deg: 1
    seed: 2
- name: 'eMc 1 deg #3'
  id: emcr1_s3
  set:
    inject.eMc_rot_deg: 1
    seed: 3
- name: 'eMc 1 deg #4'
  id: emcr1_s4
  set:
    inject.eMc_rot_deg: 1
    seed: 4
- name: 'eMc 1 deg #5'
  id: emcr1_s5
  set:
    inject.eMc_rot_deg: 1
    seed: 5
- name: 'eMc 1 deg #6'
  id: emcr1_s6
  set:
    inject.eMc_rot_deg: 1
    seed: 6
- name: 'eMc 1 deg #7'
  id: emcr1_s7
  set:
    inject.eMc_rot_deg: 1
    seed: 7
- name: 'eMc 1 deg #8'
  id: emcr1_s8
  set:
    inject.eMc_rot_deg: 1
    seed: 8
- name: 'eMc 1 deg #9'
  id: emcr1_s9
  set:
    inject.eMc_rot_deg: 1
    seed: 9
- name: 'eMc 1 deg #10'
  id: emcr1_s10
  set:
    inject.eMc_rot_deg: 1
    seed: 10
- name: 'eMc 1 deg #11'
  id: emcr1_s11
  set:
    inject.eMc_rot_deg: 1
    seed: 11
- name: 'eMc 1 deg #12'
  id: emcr1_s12
  set:
    inject.eMc_rot_deg: 1
    seed: 12
- name: 'eMc 1 deg #13'
  id: emcr1_s13
  set:
    inject.eMc_rot_deg: 1
    seed: 13
- name: 'eMc 1 deg #14'
  id: emcr1_s14
  set:
    inject.eMc_rot_deg: 1
    seed: 14
- name: 'eMc 1 deg #15'
  id: emcr1_s15
  set:
    inject.eMc_rot_deg: 1
    seed: 15
- name: 'eMc 1 deg #16'
  id: emcr1_s16
  set:
    inject.eMc_rot_deg: 1
    seed: 16
- name: 'eMc 1 deg #17'
  id: emcr1_s17
  set:
    inject.eMc_rot_deg: 1
    seed: 17
- name: 'eMc 1 deg #18'
  id: emcr1_s18
  set:
    inject.eMc_rot_deg: 1
    seed: 18
- name: 'eMc 1 deg #19'
  id: emcr1_s19
  set:
    inject.eMc_rot_deg: 1
    seed: 19
- name: 'eMc 3 deg #0'
  id: emcr3_s0
  set:
    inject.eMc_rot_deg: 3
    seed: 0
- name: 'eMc 3 deg #1'
  id: emcr3_s1
  set:
    inject.eMc_rot_deg: 3
    seed: 1
- name: 'eMc 3 deg #2'
  id: emcr3_s2
  set:
    inject.eMc_rot_deg: 3
    seed: 2
- name: 'eMc 3 deg #3'
  id: emcr3_s3
  set:
    inject.eMc_rot_deg: 3
    seed: 3
- name: 'eMc 3 deg #4'
  id: emcr3_s4
  set:
    inject.eMc_rot_deg: 3
    seed: 4
- name: 'eMc 3 deg #5'
  id: emcr3_s5
  set:
    inject.eMc_rot_deg: 3
    seed: 5
- name: 'eMc 3 deg #6'
  id: emcr3_s6
  set:
    inject.eMc_rot_deg: 3
    seed: 6
- name: 'eMc 3 deg #7'
  id: emcr3_s7
  set:
    inject.eMc_rot_deg: 3
    seed: 7
- name: 'eMc 3 deg #8'
  id: emcr3_s8
  set:
    inject.eMc_rot_deg: 3
    seed: 8
- name: 'eMc 3 deg #9'
  id: emcr3_s9
  set:
    inject.eMc_rot_deg: 3
    seed: 9
- name: 'eMc 3 deg #10'
  id: emcr3_s10
  set:
    inject.eMc_rot_deg: 3
    seed: 10
- name: 'eMc 3 deg #11'
  id: emcr3_s11
  set:
    inject.eMc_rot_deg: 3
    seed: 11
- name: 'eMc 3 deg #12'
  id: emcr3_s12
  set:
    inject.eMc_rot_deg: 3
    seed: 12
- name: 'eMc 3 deg #13'
  id: emcr3_s13
  set:
    inject.eMc_rot_deg: 3
    seed: 13
- name: 'eMc 3 deg #14'
  id: emcr3_s14
  set:
    inject.eMc_rot_deg: 3
    seed: 14
- name: 'eMc 3 deg #15'
  id: emcr3_s15
  set:
    inject.eMc_rot_deg: 3
    seed: 15
- name: 'eMc 3 deg #16'
  id: emcr3_s16
  set:
    inject.eMc_rot_deg: 3
    seed: 16
- name: 'eMc 3 deg #17'
  id: emcr3_s17
  set:
    inject.eMc_rot_deg: 3
    seed: 17
- name: 'eMc 3 deg #18'
  id: emcr3_s18
  set:
    inject.eMc_rot_deg: 3
    seed: 18
- name: 'eMc 3 deg #19'
  id: emcr3_s19
  set:
    inject.eMc_rot_deg: 3
    seed: 19
- name: 'eMc 5 deg #0'
  id: emcr5_s0
  set:
    inject.eMc_rot_deg: 5
    seed: 0
- name: 'eMc 5 deg #1'
  id: emcr5_s1
  set:
    inject.eMc_rot_deg: 5
    seed: 1
- name: 'eMc 5 deg #2'
  id: emcr5_s2
  set:
    inject.eMc_rot_deg: 5
    seed: 2
- name: 'eMc 5 deg #3'
  id: emcr5_s3
  set:
    inject.eMc_rot_deg: 5
    seed: 3
- name: 'eMc 5 deg #4'
  id: emcr5_s4
  set:
    inject.eMc_rot_deg: 5
    seed: 4
- name: 'eMc 5 deg #5'
  id: emcr5_s5
  set:
    inject.eMc_rot_deg: 5
    seed: 5
- name: 'eMc 5 deg #6'
  id: emcr5_s6
  set:
    inject.eMc_rot_deg: 5
    seed: 6
- name: 'eMc 5 deg #7'
  id: emcr5_s7
  set:
    inject.eMc_rot_deg: 5
    seed: 7
- name: 'eMc 5 deg #8'
  id: emcr5_s8
  set:
    inject.eMc_rot_deg: 5
    seed: 8
- name: 'eMc 5 deg #9'
  id: emcr5_s9
  set:
    inject.eMc_rot_deg: 5
    seed: 9
- name: 'eMc 5 deg #10'
  id: emcr5_s10
  set:
    inject.eMc_rot_deg: 5
    seed: 10
- name: 'eMc 5 deg #11'
  id: emcr5_s11
  set:
    inject.eMc_rot_deg: 5
    seed: 11
- name: 'eMc 5 deg #12'
  id: emcr5_s12
  set:
    inject.eMc_rot_deg: 5
    seed: 12
- name: 'eMc 5 deg #13'
  id: emcr5_s13
  set:
    inject.eMc_rot_deg: 5
    seed: 13
- name: 'eMc 5 deg #14'
  id: emcr5_s14
  set:
    inject.eMc_rot_deg: 5
    seed: 14
- name: 'eMc 5 deg #15'
  id: emcr5_s15
  set:
    inject.eMc_rot_deg: 5
    seed: 15
- name: 'eMc 5 deg #16'
  id: emcr5_s16
  set:
    inject.eMc_rot_deg: 5
    seed: 16
- name: 'eMc 5 deg #17'
  id: emcr5_s17
  set:
    inject.eMc_rot_deg: 5
    seed: 17
- name: 'eMc 5 deg #18'
  id: emcr5_s18
  set:
    inject.eMc_rot_deg: 5
    seed: 18
- name: 'eMc 5 deg #19'
  id: emcr5_s19
  set:
    inject.eMc_rot_deg: 5
    seed: 19
- name: 'eMc 5 mm #0'
  id: emct5_s0
  set:
    inject.eMc_trans_mm: 5
    seed: 0
- name: 'eMc 5 mm #1'
  id: emct5_s1
  set:
    inject.eMc_trans_mm: 5
    seed: 1
- name: 'eMc 5 mm #2'
  id: emct5_s2
  set:
    inject.eMc_trans_mm: 5
    seed: 2
- name: 'eMc 5 mm #3'
  id: emct5_s3
  set:
    inject.eMc_trans_mm: 5
    seed: 3
- name: 'eMc 5 mm #4'
  id: emct5_s4
  set:
    inject.eMc_trans_mm: 5
    seed: 4
- name: 'eMc 5 mm #5'
  id: emct5_s5
  set:
    inject.eMc_trans_mm: 5
    seed: 5
- name: 'eMc 5 mm #6'
  id: emct5_s6
  set:
    inject.eMc_trans_mm: 5
    seed: 6
- name: 'eMc 5 mm #7'
  id: emct5_s7
  set:
    inject.eMc_trans_mm: 5
    seed: 7
- name: 'eMc 5 mm #8'
  id: emct5_s8
  set:
    inject.eMc_trans_mm: 5
    seed: 8
- name: 'eMc 5 mm #9'
  id: emct5_s9
  set:
    inject.eMc_trans_mm: 5
    seed: 9
- name: 'eMc 5 mm #10'
  id: emct5_s10
  set:
    inject.eMc_trans_mm: 5
    seed: 10
- name: 'eMc 5 mm #11'
  id: emct5_s11
  set:
    inject.eMc_trans_mm: 5
    seed: 11
- name: 'eMc 5 mm #12'
  id: emct5_s12
  set:
    inject.eMc_trans_mm: 5
    seed: 12
- name: 'eMc 5 mm #13'
  id: emct5_s13
  set:
    inject.eMc_trans_mm: 5
    seed: 13
- name: 'eMc 5 mm #14'
  id: emct5_s14
  set:
    inject.eMc_trans_mm: 5
    seed: 14
- name: 'eMc 5 mm #15'
  id: emct5_s15
  set:
    inject.eMc_trans_mm: 5
    seed: 15
- name: 'eMc 5 mm #16'
  id: emct5_s16
  set:
    inject.eMc_trans_mm: 5
    seed: 16
- name: 'eMc 5 mm #17'
  id: emct5_s17
  set:
    inject.eMc_trans_mm: 5
    seed: 17
- name: 'eMc 5 mm #18'
  id: emct5_s18
  set:
    inject.eMc_trans_mm: 5
    seed: 18
- name: 'eMc 5 mm #19'
  id: emct5_s19
  set:
    inject.eMc_trans_mm: 5
    seed: 19
- name: 'eMc 10 mm #0'
  id: emct10_s0
  set:
    inject.eMc_trans_mm: 10
    seed: 0
- name: 'eMc 10 mm #1'
  id: emct10_s1
  set:
    inject.eMc_trans_mm: 10
    seed: 1
- name: 'eMc 10 mm #2'
  id: emct10_s2
  set:
    inject.eMc_trans_mm: 10
    seed: 2
- name: 'eMc 10 mm #3'
  id: emct10_s3
  set:
    inject.eMc_trans_mm: 10
    seed: 3
- name: 'eMc 10 mm #4'
  id: emct10_s4
  set:
    inject.eMc_trans_mm: 10
    seed: 4
- name: 'eMc 10 mm #5'
  id: emct10_s5
  set:
    inject.eMc_trans_mm: 10
    seed: 5
- name: 'eMc 10 mm #6'
  id: emct10_s6
  set:
    inject.eMc_trans_mm: 10
    seed: 6
- name: 'eMc 10 mm #7'
  id: emct10_s7
  set:
    inject.eMc_trans_mm: 10
    seed: 7
- name: 'eMc 10 mm #8'
  id: emct10_s8
  set:
    inject.eMc_trans_mm: 10
    seed: 8
- name: 'eMc 10 mm #9'
  id: emct10_s9
  set:
    inject.eMc_trans_mm: 10
    seed: 9
- name: 'eMc 10 mm #10'
  id: emct10_s10
  set:
    inject.eMc_trans_mm: 10
    seed: 10
- name: 'eMc 10 mm #11'
  id: emct10_s11
  set:
    inject.eMc_trans_mm: 10
    seed: 11
- name: 'eMc 10 mm #12'
  id: emct10_s12
  set:
    inject.eMc_trans_mm: 10
    seed: 12
- name: 'eMc 10 mm #13'
  id: emct10_s13
  set:
    inject.eMc_trans_mm: 10
    seed: 13
- name: 'eMc 10 mm #14'
  id: emct10_s14
  set:
    inject.eMc_trans_mm: 10
    seed: 14
- name: 'eMc 10 mm #15'
  id: emct10_s15
  set:
    inject.eMc_trans_mm: 10
    seed: 15
- name: 'eMc 10 mm #16'
  id: emct10_s16
  set:
    inject.eMc_trans_mm: 10
    seed: 16
- name: 'eMc 10 mm #17'
  id: emct10_s17
  set:
    inject.eMc_trans_mm: 10
    seed: 17
- name: 'eMc 10 mm #18'
  id: emct10_s18
  set:
    inject.eMc_trans_mm: 10
    seed: 18
- name: 'eMc 10 mm #19'
  id: emct10_s19
  set:
    inject.eMc_trans_mm: 10
    seed: 19
- name: 'eMc 20 mm #0'
  id: emct20_s0
  set:
    inject.eMc_trans_mm: 20
    seed: 0
- name: 'eMc 20 mm #1'
  id: emct20_s1
  set:
    inject.eMc_trans_mm: 20
    seed: 1
- name: 'eMc 20 mm #2'
  id: emct20_s2
  set:
    inject.eMc_trans_mm: 20
    seed: 2
- name: 'eMc 20 mm #3'
  id: emct20_s3
  set:
    inject.eMc_trans_mm: 20
    seed: 3
- name: 'eMc 20 mm #4'
  id: emct20_s4
  set:
    inject.eMc_trans_mm: 20
    seed: 4
- name: 'eMc 20 mm #5'
  id: emct20_s5
  set:
    inject.eMc_trans_mm: 20
    seed: 5
- name: 'eMc 20 mm #6'
  id: emct20_s6
  set:
    inject.eMc_trans_mm: 20
    seed: 6
- name: 'eMc 20 mm #7'
  id: emct20_s7
  set:
    inject.eMc_trans_mm: 20
    seed: 7
- name: 'eMc 20 mm #8'
  id: emct20_s8
  set:
    inject.eMc_trans_mm: 20
    seed: 8
- name: 'eMc 20 mm #9'
  id: emct20_s9
  set:
    inject.eMc_trans_mm: 20
    seed: 9
- name: 'eMc 20 mm #10'
  id: emct20_s10
  set:
    inject.eMc_trans_mm: 20
    seed: 10
- name: 'eMc 20 mm #11'
  id: emct20_s11
  set:
    inject.eMc_trans_mm: 20
    seed: 11
- name: 'eMc 20 mm #12'
  id: emct20_s12
  set:
    inject.eMc_trans_mm: 20
    seed: 12
- name: 'eMc 20 mm #13'
  id: emct20_s13
  set:
    inject.eMc_trans_mm: 20
    seed: 13
- name: 'eMc 20 mm #14'
  id: emct20_s14
  set:
    inject.eMc_trans_mm: 20
    seed: 14
- name: 'eMc 20 mm #15'
  id: emct20_s15
  set:
    inject.eMc_trans_mm: 20
    seed: 15
- name: 'eMc 20 mm #16'
  id: emct20_s16
  set:
    inject.eMc_trans_mm: 20
    seed: 16
- name: 'eMc 20 mm #17'
  id: emct20_s17
  set:
    inject.eMc_trans_mm: 20
    seed: 17
- name: 'eMc 20 mm #18'
  id: emct20_s18
  set:
    inject.eMc_trans_mm: 20
    seed: 18
- name: 'eMc 20 mm #19'
  id: emct20_s19
  set:
    inject.eMc_trans_mm: 20
    seed: 19
- name: 'noise 0.25 px #0'
  id: noise0p25_s0
  set:
    camera.noise_px: 0.25
    seed: 0
- name: 'noise 0.25 px #1'
  id: noise0p25_s1
  set:
    camera.noise_px: 0.25
    seed: 1
- name: 'noise 0.25 px #2'
  id: noise0p25_s2
  set:
    camera.noise_px: 0.25
    seed: 2
- name: 'noise 0.25 px #3'
  id: noise0p25_s3
  set:
    camera.noise_px: 0.25
    seed: 3
- name: 'noise 0.25 px #4'
  id: noise0p25_s4
  set:
    camera.noise_px: 0.25
    seed: 4
- name: 'noise 0.25 px #5'
  id: noise0p25_s5
  set:
    camera.noise_px: 0.25
    seed: 5
- name: 'noise 0.25 px #6'
  id: noise0p25_s6
  set:
    camera.noise_px: 0.25
    seed: 6
- name: 'noise 0.25 px #7'
  id: noise0p25_s7
  set:
    camera.noise_px: 0.25
    seed: 7
- name: 'noise 0.25 px #8'
  id: noise0p25_s8
  set:
    camera.noise_px: 0.25
    seed: 8
- name: 'noise 0.25 px #9'
  id: noise0p25_s9
  set:
    camera.noise_px: 0.25
    seed: 9
- name: 'noise 0.25 px #10'
  id: noise0p25_s10
  set:
    camera.noise_px: 0.25
    seed: 10
- name: 'noise 0.25 px #11'
  id: noise0p25_s11
  set:
    camera.noise_px: 0.25
    seed: 11
- name: 'noise 0.25 px #12'
  id: noise0p25_s12
  set:
    camera.noise_px: 0.25
    seed: 12
- name: 'noise 0.25 px #13'
  id: noise0p25_s13
  set:
    camera.noise_px: 0.25
    seed: 13
- name: 'noise 0.25 px #14'
  id: noise0p25_s14
  set:
    camera.noise_px: 0.25
    seed: 14
- name: 'noise 0.25 px #15'
  id: noise0p25_s15
  set:
    camera.noise_px: 0.25
    seed: 15
- name: 'noise 0.25 px #16'
  id: noise0p25_s16
  set:
    camera.noise_px: 0.25
    seed: 16
- name: 'noise 0.25 px #17'
  id: noise0p25_s17
  set:
    camera.noise_px: 0.25
    seed: 17
- name: 'noise 0.25 px #18'
  id: noise0p25_s18
  set:
    camera.noise_px: 0.25
    seed: 18
- name: 'noise 0.25 px #19'
  id: noise0p25_s19
  set:
    camera.noise_px: 0.25
    seed: 19
- name: 'noise 0.5 px #0'
  id: noise0p5_s0
  set:
    camera.noise_px: 0.5
    seed: 0
- name: 'noise 0.5 px #1'
  id: noise0p5_s1
  set:
    camera.noise_px: 0.5
    seed: 1
- name: 'noise 0.5 px #2'
  id: noise0p5_s2
  set:
    camera.noise_px: 0.5
    seed: 2
- name: 'noise 0.5 px #3'
  id: noise0p5_s3
  set:
    camera.noise_px: 0.5
    seed: 3
- name: 'noise 0.5 px #4'
  id: noise0p5_s4
  set:
    camera.noise_px: 0.5
    seed: 4
- name: 'noise 0.5 px #5'
  id: noise0p5_s5
  set:
    camera.noise_px: 0.5
    seed: 5
- name: 'noise 0.5 px #6'
  id: noise0p5_s6
  set:
    camera.noise_px: 0.5
    seed: 6
- name: 'noise 0.5 px #7'
  id: noise0p5_s7
  set:
    camera.noise_px: 0.5
    seed: 7
- name: 'noise 0.5 px #8'
  id: noise0p5_s8
  set:
    camera.noise_px: 0.5
    seed: 8
- name: 'noise 0.5 px #9'
  id: noise0p5_s9
  set:
    camera.noise_px: 0.5
    seed: 9
- name: 'noise 0.5 px #10'
  id: noise0p5_s10
  set:
    camera.noise_px: 0.5
    seed: 10
- name: 'noise 0.5 px #11'
  id: noise0p5_s11
  set:
    camera.noise_px: 0.5
    seed: 11
- name: 'noise 0.5 px #12'
  id: noise0p5_s12
  set:
    camera.noise_px: 0.5
    seed: 12
- name: 'noise 0.5 px #13'
  id: noise0p5_s13
  set:
    camera.noise_px: 0.5
    seed: 13
- name: 'noise 0.5 px #14'
  id: noise0p5_s14
  set:
    camera.noise_px: 0.5
    seed: 14
- name: 'noise 0.5 px #15'
  id: noise0p5_s15
  set:
    camera.noise_px: 0.5
    seed: 15
- name: 'noise 0.5 px #16'
  id: noise0p5_s16
  set:
    camera.noise_px: 0.5
    seed: 16
- name: 'noise 0.5 px #17'
  id: noise0p5_s17
  set:
    camera.noise_px: 0.5
    seed: 17
- name: 'noise 0.5 px #18'
  id: noise0p5_s18
  set:
    camera.noise_px: 0.5
    seed: 18
- name: 'noise 0.5 px #19'
  id: noise0p5_s19
  set:
    camera.noise_px: 0.5
    seed: 19
- name: 'noise 1 px #0'
  id: noise1_s0
  set:
    camera.noise_px: 1.0
    seed: 0
- name: 'noise 1 px #1'
  id: noise1_s1
  set:
    camera.noise_px: 1.0
    seed: 1
- name: 'noise 1 px #2'
  id: noise1_s2
  set:
    camera.noise_px: 1.0
    seed: 2
- name: 'noise 1 px #3'
  id: noise1_s3
  set:
    camera.noise_px: 1.0
    seed: 3
- name: 'noise 1 px #4'
  id: noise1_s4
  set:
    camera.noise_px: 1.0
    seed: 4
- name: 'noise 1 px #5'
  id: noise1_s5
  set:
    camera.noise_px: 1.0
    seed: 5
- name: 'noise 1 px #6'
  id: noise1_s6
  set:
    camera.noise_px: 1.0
    seed: 6
- name: 'noise 1 px #7'
  id: noise1_s7
  set:
    camera.noise_px: 1.0
    seed: 7
- name: 'noise 1 px #8'
  id: noise1_s8
  set:
    camera.noise_px: 1.0
    seed: 8
- name: 'noise 1 px #9'
  id: noise1_s9
  set:
    camera.noise_px: 1.0
    seed: 9
- name: 'noise 1 px #10'
  id: noise1_s10
  set:
    camera.noise_px: 1.0
    seed: 10
- name: 'noise 1 px #11'
  id: noise1_s11
  set:
    camera.noise_px: 1.0
    seed: 11
- name: 'noise 1 px #12'
  id: noise1_s12
  set:
    camera.noise_px: 1.0
    seed: 12
- name: 'noise 1 px #13'
  id: noise1_s13
  set:
    camera.noise_px: 1.0
    seed: 13
- name: 'noise 1 px #14'
  id: noise1_s14
  set:
    camera.noise_px: 1.0
    seed: 14
- name: 'noise 1 px #15'
  id: noise1_s15
  set:
    camera.noise_px: 1.0
    seed: 15
- name: 'noise 1 px #16'
  id: noise1_s16
  set:
    camera.noise_px: 1.0
    seed: 16
- name: 'noise 1 px #17'
  id: noise1_s17
  set:
    camera.noise_px: 1.0
    seed: 17
- name: 'noise 1 px #18'
  id: noise1_s18
  set:
    camera.noise_px: 1.0
    seed: 18
- name: 'noise 1 px #19'
  id: noise1_s19
  set:
    camera.noise_px: 1.0
    seed: 19
variants:
- name: SPJASM
  id: spjasm
  set:
    controller.law: spjasm
    controller.gain:
      kind: adaptive
- name: SPJESM
  id: spjesm
  set:
    controller.law: spjesm
    controller.gain:
      kind: constant
      lam: 0.5
    controller.alpha: 0.75
- name: ESM
  id: esm
  set:
    controller.law: esm
    controller.gain:
      kind: constant
      lam: 0.5
- name: MESM
  id: mesm
  set:
    controller.law: mesm
    controller.gain:
      kind: constant
      lam: 0.5
