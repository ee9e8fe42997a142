# The LV free wall (the generic heart has its RV on +x, so the LV free wall faces -x):
# the epicardial node nearest to a mid-ventricular point, dragged 5 mm outward (-x).
edits:
  - nearest_to: [-36.0, 3.0, 50.0]
    nearest_in: rest
    time: 0.10
    offset: [-5.0, 0.0, 0.0]
    window: 0.015
