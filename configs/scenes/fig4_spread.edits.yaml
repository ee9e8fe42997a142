edits:
  - node: 210            # grid (10, 10), the middle of the sheet
    time: 0.10
    offset: [0.0, 0.0, 25.0]
    window: 0.15
