# The analytic field sampled into vortex_pair.npz (tools/make_flow_grid.py): two Lamb-Oseen vortices
# of opposite sign on either side of the path (y = +-0.7 m), 1.2 m apart along it; between them the
# water flows along and across the path at up to about 0.05 m/s.
field: sum
parts:
  - {field: vortex, center: [1.0, 0.7, 0.0], axis: [0, 0, 1], circulation: 0.15, core_radius: 0.35}
  - {field: vortex, center: [2.2, -0.7, 0.0], axis: [0, 0, 1], circulation: -0.15, core_radius: 0.35}
