# Two drags on the falling shell. B starts inside A's window, so B's start moves to
# A's start and both are computed together (ARCHITECTURE 8.6). Offsets are from the
# node's pilot position at the end of its window (the sheet keeps falling).
edits:
  - node: 126            # grid (6, 6)
    time: 0.10           # s, drag start
    offset: [0.0, 0.0, 20.0]   # lift 20 mm out of the falling sheet
    window: 0.15         # s: due at 0.25 s
  - node: 273            # grid (13, 13), 50 mm away along the diagonal
    time: 0.18           # inside A's window
    offset: [5.0, 0.0, 15.0]
    window: 0.15         # due at 0.33 s
