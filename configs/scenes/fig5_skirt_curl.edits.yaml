# Paper Fig. 5: twelve hem nodes of the walking skirt (ring 54, around-index 0..11)
# driven onto a curl pose: the hem segment curls up (up to 80 mm) and in (up to 40 mm)
# along a half sine, relative to each node's pilot position at the pose time.
# Generated: s = (a + 1) / 13, offset = -40 sin(pi s) * radial(a) + [0, 0, 80 sin(pi s)],
# radial(a) = [cos(2 pi a / 36), sin(2 pi a / 36), 0].
edits:
  - nodes: [1944, 1945, 1946, 1947, 1948, 1949, 1950, 1951, 1952, 1953, 1954, 1955]
    time: 0.50          # s: the drag starts
    window: 0.50        # s: the pose is due at 1.0 s
    offsets:
      - [-9.573, -0.000, 19.145]
      - [-18.307, -3.228, 37.178]
      - [-24.925, -9.072, 53.050]
      - [-28.509, -16.460, 65.839]
      - [-28.651, -24.041, 74.801]
      - [-25.524, -30.418, 79.417]
      - [-19.854, -34.388, 79.417]
      - [-12.792, -35.145, 74.801]
      - [-5.716, -32.419, 65.839]
      - [-0.000, -26.525, 53.050]
      - [3.228, -18.307, 37.178]
      - [3.274, -8.995, 19.145]
