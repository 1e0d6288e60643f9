# Fresh currents for the adaptive controller, none of them used while choosing its settings
# (torchagent evaluate scenes/cases/adaptive_validation.yaml -o runs/validation --methods adaptive).
# All on the 12 BL straight path; speeds 0.028-0.04 m/s (0.27-0.38 of the agent's own speed);
# held_out marks a direction none of the library's 14 is.
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: side_strong, scene: ../long_straight.yaml, current: [0.0, -0.04, 0.0]}
  - {name: above, scene: ../long_straight.yaml, current: [0.0, 0.0, -0.035]}
  - {name: head_side, scene: ../long_straight.yaml, current: [-0.02, 0.02, 0.0], held_out: true}
  - {name: tail_up, scene: ../long_straight.yaml, current: [0.025, 0.0, 0.025], held_out: true}
  - {name: side_down, scene: ../long_straight.yaml, current: [0.0, 0.025, -0.025], held_out: true}
  - {name: head_up, scene: ../long_straight.yaml, current: [-0.035, 0.0, 0.01], held_out: true}
  - {name: oblique_2, scene: ../long_straight.yaml, current: [0.01, -0.03, 0.02], held_out: true}
  - {name: oblique_3, scene: ../long_straight.yaml, current: [-0.025, -0.015, -0.015], held_out: true}
