# Paper Fig. 4: the Fig. 3 drag of one node with the force spread over its
# neighbours (control.spread) and, for comparison, without (spread.enabled: false):
# with spread the final pose has no spike at the control node.
scene: thin_shell
mesh: {nx: 20, ny: 20, spacing: 5.0, thickness: 1.0}
material:
  density: 1.0e-3
  stiffness: {structural: 2.0e4, shear: 5.0e3, bending: 1.0e3}
  damping_ratio: 0.05
simulation:
  dt: 1.0e-3
  duration: 0.3
  gravity: [0.0, 0.0, -9810.0]
  output_dt: 0.01
control:
  radius: 0.5
  spread:
    enabled: true     # set false for the spiky comparison
    radius: 25.0      # mm (five grid spacings)
    falloff: cosine
