# Paper Fig. 5: the 1980-node skirt on the walking body (36 around x 55 rings; the
# waist ring is moved by the walk). Hem control points are driven onto a predefined
# curl pose (configs/scenes/fig5_skirt_curl.edits.yaml) and must all end inside D.
scene: skirt
mesh:
  n_around: 36
  n_rings: 55
  thickness: 1.0
material:
  density: 3.0e-4
  stiffness: {structural: 2.0e4, shear: 4.0e3, bending: 5.0e2}
  damping_ratio: 0.05
simulation:
  dt: 2.0e-3
  duration: 1.2     # s: the pose is due at 1.0 s
  gravity: [0.0, 0.0, -9810.0]
  drag: 0.5
  output_dt: 0.02
control:
  radius: 0.5       # mm
  spread:
    enabled: true
    radius: 40.0    # mm: about three ring spacings (ring spacing is ~12 mm)
