# Evaluation in water that varies in space (torchagent evaluate scenes/cases/fields.yaml -o runs/fields).
# The shipped field scenes with their own water, and two held out: a vortex of the other sign on the
# other side with a side current, and a jet across the path at 45 degrees. A grid's file is relative
# to this file.
plan:                 # (a) the still-water plan that is replayed: its search
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
reoptimize:           # (d) the search told the true water, every cycle
  optimizer: {method: cmaes, cmaes: {population: 40, generations: 25}}
refine: 2005          # (c) rollouts of the refine search per cycle
cases:
  - name: vortex
    scene: ../vortex_beside.yaml
    current: {field: vortex, center: [1.6, 0.7, 0.0], axis: [0, 0, 1], circulation: -0.18, core_radius: 0.4}
  - name: jet
    scene: ../jet_across.yaml
    current: {field: jet, origin: [1.6, 0.0, 0.0], direction: [0, 1, 0], speed: 0.045, width: 0.35}
  - name: shear
    scene: ../shear_along.yaml
    current: {field: shear, velocity: [-0.02, -0.024, 0.0], gradient: [[0, 0.06, 0], [0.015, 0, 0], [0, 0, 0]]}
  - name: grid
    scene: ../grid_vortex_pair.yaml
    current: {field: grid, file: ../fields/vortex_pair.npz}
  - name: vortex_side     # the other side, the other sign, and a steady side current
    scene: ../vortex_beside.yaml
    current:
      field: sum
      parts:
        - {field: vortex, center: [1.4, -0.8, 0.0], axis: [0, 0, 1], circulation: -0.2, core_radius: 0.35}
        - {field: uniform, velocity: [0.0, 0.015, 0.0]}
    held_out: true
  - name: jet_oblique     # a jet at 45 degrees to the path, against it
    scene: ../jet_across.yaml
    current: {field: jet, origin: [1.8, 0.0, 0.0], direction: [-1, 1, 0], speed: 0.04, width: 0.4}
    held_out: true
