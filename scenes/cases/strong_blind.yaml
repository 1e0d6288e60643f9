# A third held-out set, written and committed before the controller library that covers strong
# currents was tried on it (lookahead.yaml and lookahead_blind.yaml had been used to choose the
# escalation's tail and the look-ahead's threshold, so they no longer test that choice blind).
# Other paths and directions than the other cases files' and grow.yaml's: strong currents of
# 0.045-0.06 m/s on climbs, dives, spirals and gentle turns, and a truth unlike the belief
# (density +-15%, the drag table +-20%) with robust.yaml's observation noise.
#   torchagent evaluate scenes/cases/strong_blind.yaml -o runs/strong_blind --methods adaptive
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: climb_side_strong, scene: ../climb.yaml, current: [0.0, 0.05, 0.0], held_out: true}
  - {name: gentle_side_fast, scene: ../paper_gentle.yaml, current: [0.0, -0.055, 0.0], held_out: true}
  - {name: spiral_head_strong, scene: ../spiral.yaml, current: [-0.045, 0.0, 0.0], held_out: true}
  - {name: dive_turn_oblique_strong, scene: ../dive_turn.yaml, current: [0.035, 0.035, 0.0], held_out: true}
  - {name: cross_below_strong, scene: ../cross_current.yaml, current: [0.0, 0.0, 0.05], held_out: true}
  - name: u_drag_noise_side
    scene: ../u_turn.yaml
    current: [0.0, -0.035, 0.0]
    truth: {drag_scale: 1.2}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 31}
    held_out: true
  - name: s_bend_light_noise_head
    scene: ../s_bend.yaml
    current: [-0.03, 0.0, 0.0]
    truth: {density: 867}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 32}
    held_out: true
  - name: straight_thin_drag_noise
    scene: ../long_straight.yaml
    current: [0.0, 0.02, 0.04]
    truth: {drag_scale: 0.8}
    observation_noise: {position: 0.01, velocity: 0.003, heading: 2, spin: 0.01, seed: 33}
    held_out: true
