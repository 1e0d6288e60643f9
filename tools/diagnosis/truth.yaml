# the lost cases as they are, for tools/diagnose_lost.py
cases:
  - {name: oblique_drag_down, scene: ../../scenes/long_straight.yaml, current: [0.0242, 0.0242, -0.0242], truth: {drag_scale: 0.8}}
  - {name: side_lift_up, scene: ../../scenes/long_straight.yaml, current: [0.0, 0.03, 0.0], truth: {lift_scale: 1.15}}
  - {name: side_dense_noise, scene: ../../scenes/long_straight.yaml, current: [0.0, 0.035, 0.0], truth: {density: 1173}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 11}}
  - {name: oblique_light_noise, scene: ../../scenes/long_straight.yaml, current: [0.02, 0.03, -0.015], truth: {density: 867}, observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 13}}
  - {name: zigzag_side, scene: ../../scenes/zigzag.yaml, current: [0.0, 0.04, 0.0], held_out: true}
