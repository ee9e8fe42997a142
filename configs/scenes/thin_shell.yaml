# The paper's Fig. 3-4 scene: a 20 x 20 sheet falling freely under gravity, nothing fixed.
scene: thin_shell
mesh:
  nx: 20            # nodes along x
  ny: 20            # nodes along y
  spacing: 5.0      # mm between neighbouring nodes
  thickness: 1.0    # mm, for the lumped masses
material:
  density: 1.0e-3   # g/mm^3
  stiffness:        # g/s^2 per spring kind
    structural: 2.0e4
    shear: 5.0e3
    bending: 1.0e3
  damping_ratio: 0.05   # fraction of each spring's critical damping
simulation:
  dt: 1.0e-3        # s
  duration: 0.5     # s
  gravity: [0.0, 0.0, -9810.0]   # mm/s^2
  output_dt: 0.01   # s between stored samples
