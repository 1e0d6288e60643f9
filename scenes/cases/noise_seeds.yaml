# The noisy cases of robust.yaml, lookahead.yaml, lookahead_blind.yaml and strong_blind.yaml, each
# at three more seeds of its observation noise (its own seed + 100, 200 and 300; the case's
# name + _s1, _s2, _s3): 48 swims that tell a case the controller holds from one whose single
# seed happened to land inside the band. straight_thin_drag_noise is left out: re-optimisation
# told the truth does not hold it either (docs/benchmarks/horizon.md).
#   torchagent evaluate scenes/cases/noise_seeds.yaml -o runs/noise_seeds --methods adaptive
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  # robust.yaml
  - name: side_noise_s1
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 101}
  - name: side_noise_s2
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 201}
  - name: side_noise_s3
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 301}
  - name: oblique_noise_s1
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 102}
  - name: oblique_noise_s2
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 202}
  - name: oblique_noise_s3
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 302}
  - name: side_drag_noise_s1
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 103}
  - name: side_drag_noise_s2
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 203}
  - name: side_drag_noise_s3
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 303}
  - name: oblique_dense_noise_s1
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 104}
  - name: oblique_dense_noise_s2
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 204}
  - name: oblique_dense_noise_s3
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 304}
  - name: switch_noise_s1
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 105}
  - name: switch_noise_s2
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 205}
  - name: switch_noise_s3
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 305}
  - name: sharp_drag_noise_s1
    scene: ../paper_sharp.yaml
    current: [0.0, 0.025, 0.0]
    truth: {drag_scale: 0.8}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 106}
  - name: sharp_drag_noise_s2
    scene: ../paper_sharp.yaml
    current: [0.0, 0.025, 0.0]
    truth: {drag_scale: 0.8}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 206}
  - name: sharp_drag_noise_s3
    scene: ../paper_sharp.yaml
    current: [0.0, 0.025, 0.0]
    truth: {drag_scale: 0.8}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 306}
  - name: climb_noise_s1
    scene: ../climb.yaml
    current: [0.015, -0.02, 0.01]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 107}
  - name: climb_noise_s2
    scene: ../climb.yaml
    current: [0.015, -0.02, 0.01]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 207}
  - name: climb_noise_s3
    scene: ../climb.yaml
    current: [0.015, -0.02, 0.01]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 307}
  - name: below_everything_s1
    scene: ../long_straight.yaml
    current: [0.0, 0.0, 0.03]
    truth: {density: 867, drag_scale: 1.2, lift_scale: 0.85}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 108}
  - name: below_everything_s2
    scene: ../long_straight.yaml
    current: [0.0, 0.0, 0.03]
    truth: {density: 867, drag_scale: 1.2, lift_scale: 0.85}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 208}
  - name: below_everything_s3
    scene: ../long_straight.yaml
    current: [0.0, 0.0, 0.03]
    truth: {density: 867, drag_scale: 1.2, lift_scale: 0.85}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 308}
  # lookahead.yaml
  - name: side_dense_noise_s1
    scene: ../long_straight.yaml
    current: [0.0, 0.035, 0.0]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 111}
  - name: side_dense_noise_s2
    scene: ../long_straight.yaml
    current: [0.0, 0.035, 0.0]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 211}
  - name: side_dense_noise_s3
    scene: ../long_straight.yaml
    current: [0.0, 0.035, 0.0]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 311}
  - name: side_drag_noise_strong_s1
    scene: ../long_straight.yaml
    current: [0.0, -0.04, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 112}
  - name: side_drag_noise_strong_s2
    scene: ../long_straight.yaml
    current: [0.0, -0.04, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 212}
  - name: side_drag_noise_strong_s3
    scene: ../long_straight.yaml
    current: [0.0, -0.04, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 312}
  - name: oblique_light_noise_s1
    scene: ../long_straight.yaml
    current: [0.02, 0.03, -0.015]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 113}
  - name: oblique_light_noise_s2
    scene: ../long_straight.yaml
    current: [0.02, 0.03, -0.015]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 213}
  - name: oblique_light_noise_s3
    scene: ../long_straight.yaml
    current: [0.02, 0.03, -0.015]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 313}
  # lookahead_blind.yaml
  - name: side_drag_noise_fast_s1
    scene: ../long_straight.yaml
    current: [0.0, 0.045, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 121}
  - name: side_drag_noise_fast_s2
    scene: ../long_straight.yaml
    current: [0.0, 0.045, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 221}
  - name: side_drag_noise_fast_s3
    scene: ../long_straight.yaml
    current: [0.0, 0.045, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 321}
  - name: head_light_noise_s1
    scene: ../long_straight.yaml
    current: [-0.035, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 122}
  - name: head_light_noise_s2
    scene: ../long_straight.yaml
    current: [-0.035, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 222}
  - name: head_light_noise_s3
    scene: ../long_straight.yaml
    current: [-0.035, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 322}
  - name: tight_s_dense_noise_s1
    scene: ../tight_s.yaml
    current: [0.0, 0.03, 0.0]
    held_out: true
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 123}
  - name: tight_s_dense_noise_s2
    scene: ../tight_s.yaml
    current: [0.0, 0.03, 0.0]
    held_out: true
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 223}
  - name: tight_s_dense_noise_s3
    scene: ../tight_s.yaml
    current: [0.0, 0.03, 0.0]
    held_out: true
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 323}
  # strong_blind.yaml
  - name: u_drag_noise_side_s1
    scene: ../u_turn.yaml
    current: [0.0, -0.035, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 131}
  - name: u_drag_noise_side_s2
    scene: ../u_turn.yaml
    current: [0.0, -0.035, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 231}
  - name: u_drag_noise_side_s3
    scene: ../u_turn.yaml
    current: [0.0, -0.035, 0.0]
    held_out: true
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 331}
  - name: s_bend_light_noise_head_s1
    scene: ../s_bend.yaml
    current: [-0.03, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 132}
  - name: s_bend_light_noise_head_s2
    scene: ../s_bend.yaml
    current: [-0.03, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 232}
  - name: s_bend_light_noise_head_s3
    scene: ../s_bend.yaml
    current: [-0.03, 0.0, 0.0]
    held_out: true
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 332}
