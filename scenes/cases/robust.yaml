# Robust adaptation: the real world is not the one the controllers believe.
#   torchagent evaluate scenes/cases/robust.yaml -o runs/robust
# Every scene believes sea water of 1020 kg/m^3 and the agent file's tables; a case's truth
# says how the real water differs (density +-15%, the drag table +-20%, the lift table +-15%),
# and observation_noise blurs the state the controllers see (the sensors' standard deviations).
# Re-optimisation (d) is told the truth: the true water and body, the true state.
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: side_dense, scene: ../long_straight.yaml, current: [0.0, 0.03, 0.0], truth: {density: 1173}}
  - {name: side_light, scene: ../long_straight.yaml, current: [0.0, 0.03, 0.0], truth: {density: 867}}
  - {name: head_drag_up, scene: ../long_straight.yaml, current: [-0.03, 0.0, 0.0], truth: {drag_scale: 1.2}}
  - {name: oblique_drag_down, scene: ../long_straight.yaml, current: [0.0242, 0.0242, -0.0242], truth: {drag_scale: 0.8}}
  - {name: side_lift_up, scene: ../long_straight.yaml, current: [0.0, 0.03, 0.0], truth: {lift_scale: 1.15}}
  - {name: head_lift_down, scene: ../long_straight.yaml, current: [-0.03, 0.0, 0.0], truth: {lift_scale: 0.85}}
  - name: side_noise
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 1}
  - name: oblique_noise
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 2}
  - name: head_strong_dense
    scene: ../long_straight.yaml
    current: [-0.05, 0.0, 0.0]
    truth: {density: 1173}
  - name: side_drag_noise
    scene: ../long_straight.yaml
    current: [0.0, 0.03, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 3}
  - name: oblique_dense_noise
    scene: ../long_straight.yaml
    current: [0.0242, 0.0242, -0.0242]
    truth: {density: 1173}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 4}
  - name: switch_noise      # a side current that switches to the other side after 20 s
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 5}
  - name: switch_light
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, 0.03, 0.0]}, {t: 20, velocity: [0.0, 0.03, 0.0]}, {t: 21, velocity: [0.0, -0.03, 0.0]}]
    truth: {density: 867}
  - {name: sharp_side_dense, scene: ../paper_sharp.yaml, current: [0.0, 0.025, 0.0], truth: {density: 1173}}
  - name: sharp_drag_noise
    scene: ../paper_sharp.yaml
    current: [0.0, 0.025, 0.0]
    truth: {drag_scale: 0.8}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 6}
  - name: climb_noise
    scene: ../climb.yaml
    current: [0.015, -0.02, 0.01]
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 7}
  - {name: climb_lift_dense, scene: ../climb.yaml, current: [0.015, -0.02, 0.01], truth: {density: 1173, lift_scale: 0.85}}
  - name: below_everything
    scene: ../long_straight.yaml
    current: [0.0, 0.0, 0.03]
    truth: {density: 867, drag_scale: 1.2, lift_scale: 0.85}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 8}
