# Paper Fig. 3: the free-falling 400-node thin shell; two nodes are dragged with
# overlapping windows and must end inside their target sets D (r_D = 0.5 mm) at the
# end of their windows. Run:  heartsteer edit --scene configs/scenes/fig3_drag.yaml \
#   --edits configs/scenes/fig3_drag.edits.yaml --out results/demo/fig3/controlled.h5
scene: thin_shell
mesh:
  nx: 20            # 20 x 20 = 400 nodes
  ny: 20
  spacing: 5.0      # mm
  thickness: 1.0
material:
  density: 1.0e-3
  stiffness: {structural: 2.0e4, shear: 5.0e3, bending: 1.0e3}
  damping_ratio: 0.05
simulation:
  dt: 1.0e-3
  duration: 0.4     # s: both windows end by 0.33 s
  gravity: [0.0, 0.0, -9810.0]
  output_dt: 0.01
control:
  method: locally_optimal
  radius: 0.5       # r_D, mm
  spread:
    enabled: true
    radius: 15.0    # mm: three grid spacings
