# A node on the beating generic heart's LV free wall is dragged 5 mm outward
# (configs/scenes/heart_drag.edits.yaml). It must reach D while the rest of the heart
# keeps the pilot's motion: nodes farther than three spread radii deviate from the
# pilot by less than 5 % of the drag distance at the end of the drag. The drag is
# quick (15 ms, shorter than the ~25 ms an elastic wave takes to cross the heart);
# a slow drag lets the whole wall follow (a quasi-static elastic response decays
# only like 1/distance).
scene: heart
mesh:
  resolution: 1.0
  layers: 4
simulation:
  dt: 1.0e-3
  duration: 0.25    # s: systole, where the heart moves most
  output_dt: 0.01
control:
  radius: 0.5       # r_D, mm
  spread:
    enabled: true
    radius: null    # three median structural spring lengths
