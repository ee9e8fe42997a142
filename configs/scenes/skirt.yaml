# The paper's Fig. 5 scene: a flared skirt hanging from a waist ring that walks
# (hip sway and swing). The waist nodes are prescribed; the rest is simulated.
scene: skirt
mesh:
  n_around: 36      # nodes around the skirt
  n_rings: 55       # rings from waist to hem (36 x 55 = 1980 nodes)
  thickness: 1.0    # mm
material:
  density: 3.0e-4   # g/mm^3 (light fabric)
  stiffness:        # g/s^2: stiff enough that the skirt stretches ~1 % under its weight
    structural: 2.0e5
    shear: 2.0e4
    bending: 1.0e3
  damping_ratio: 0.05
simulation:
  dt: 2.0e-3
  duration: 2.0
  gravity: [0.0, 0.0, -9810.0]
  drag: 0.5         # 1/s, air resistance
  output_dt: 0.02
