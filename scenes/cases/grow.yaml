# Training cases for growing a library (torchagent library grow LIB scenes/cases/grow.yaml -o GROWN.npz): none of them is a case of adaptive.yaml, adaptive_validation.yaml, robust.yaml or coverage.yaml.
# Currents of 0.03-0.06 m/s from directions those files (and coverage.yaml) do not use, on the shipped scenes' paths and two
# more shapes (s_bend, dive_turn); grow perturbs each further (--perturbations). Only what the cases
# swim matters to grow: plan, reoptimize and refine are evaluate's, kept so the file also evaluates.
plan:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005
cases:
  - {name: side_up, scene: ../long_straight.yaml, current: [0.0, -0.028, 0.028]}
  - {name: tail_side, scene: ../long_straight.yaml, current: [0.035, 0.03, 0.0]}
  - name: turn_about     # a current from below-right that swings round to tail-down after 20 s
    scene: ../long_straight.yaml
    current: [{t: 0, velocity: [0.0, -0.035, 0.02]}, {t: 20, velocity: [0.0, -0.035, 0.02]}, {t: 22, velocity: [0.03, 0.0, -0.03]}]
  - {name: straight_tail_down, scene: ../straight.yaml, current: [0.02, 0.0, -0.04]}
  - {name: cross_back, scene: ../cross_current.yaml, current: [0.03, -0.03, 0.0]}
  - {name: gentle_outward, scene: ../paper_gentle.yaml, current: [0.012, -0.033, 0.0]}
  - {name: sharp_head_up, scene: ../paper_sharp.yaml, current: [-0.02, 0.0, 0.03]}
  - {name: climb_head_down, scene: ../climb.yaml, current: [-0.025, 0.025, -0.02]}
  - {name: s_bend_oblique, scene: ../s_bend.yaml, current: [0.025, -0.02, 0.025]}
  - {name: dive_turn_head, scene: ../dive_turn.yaml, current: [-0.03, -0.03, 0.0]}
  # faster than the library's fastest (0.055 m/s), in directions no other cases file uses
  - {name: fast_side_down, scene: ../long_straight.yaml, current: [0.0, -0.045, -0.04]}
  - {name: fast_head_up, scene: ../long_straight.yaml, current: [-0.04, 0.0, 0.045]}
  - {name: fast_tail_side, scene: ../long_straight.yaml, current: [0.045, -0.04, 0.0]}
  - {name: fast_gentle_up, scene: ../paper_gentle.yaml, current: [0.0, 0.04, 0.045]}
