# The generic biventricular heart beating on its own (the pilot of a patient run).
scene: heart
mesh:
  resolution: 1.0   # node density; 1.0 gives about 3372 nodes
  layers: 4         # wall layers from endocardium to epicardium
material:
  density: 1.06e-3      # g/mm^3, myocardium
  youngs_modulus: 2.0e4 # Pa: passive myocardium is 10-50 kPa
  damping_ratio: 0.2
simulation:
  dt: 1.0e-3
  duration: 0.8     # one beat
  drag: 5.0         # 1/s, the surrounding tissue and blood
  output_dt: 0.01
anchors:
  region: apex      # the epicardial apex is held and the base descends, as cine images show (or: base)
  apex_radius: 30.0 # mm: the apical patch held
  stiffness: 2.0e4  # g/s^2 per anchored node: held near its rest position
  damping_ratio: 0.5  # of the critical damping of the lightest anchored node
heartbeat:
  enabled: true
  period: 0.8       # s
  systole: 0.35     # fraction of the cycle at peak contraction
  relaxation: 0.6   # fraction of the cycle when relaxation ends
  fibre: -0.18      # active strain along the fibres
  sheet: 0.50       # across the wall (thickening)
  cross: -0.15      # across the fibres in the wall plane
  transmural: 0.2   # gradient across the wall: the active strain x1.2 at the endocardium, x0.8 at the epicardium
solver:
  position_tol: 1.0e-5  # mm: CG also stops once every node's next position is this close
