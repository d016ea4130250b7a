# A steel girder over spans of 20, 25 and 20 m (shm.simulate.scenarios.girder_document): g0 pinned,
# rollers (uy fixed) at g4, g8, g12; 4 elements per span; C_n = 1e-3 K_n in the baseline.
name: girder-3span
nodes:
  g0: [0.0, 0.0]
  g1: [5.0, 0.0]
  g2: [10.0, 0.0]
  g3: [15.0, 0.0]
  g4: [20.0, 0.0]
  g5: [26.25, 0.0]
  g6: [32.5, 0.0]
  g7: [38.75, 0.0]
  g8: [45.0, 0.0]
  g9: [50.0, 0.0]
  g10: [55.0, 0.0]
  g11: [60.0, 0.0]
  g12: [65.0, 0.0]
materials:
  steel: {E: 210000000000.0, density: 7850.0}
sections:
  deck: {A: 0.02, I: 0.0004}
elements:
  e1:
    type: frame2d
    nodes: [g0, g1]
    material: steel
    section: deck
  e2:
    type: frame2d
    nodes: [g1, g2]
    material: steel
    section: deck
  e3:
    type: frame2d
    nodes: [g2, g3]
    material: steel
    section: deck
  e4:
    type: frame2d
    nodes: [g3, g4]
    material: steel
    section: deck
  e5:
    type: frame2d
    nodes: [g4, g5]
    material: steel
    section: deck
  e6:
    type: frame2d
    nodes: [g5, g6]
    material: steel
    section: deck
  e7:
    type: frame2d
    nodes: [g6, g7]
    material: steel
    section: deck
  e8:
    type: frame2d
    nodes: [g7, g8]
    material: steel
    section: deck
  e9:
    type: frame2d
    nodes: [g8, g9]
    material: steel
    section: deck
  e10:
    type: frame2d
    nodes: [g9, g10]
    material: steel
    section: deck
  e11:
    type: frame2d
    nodes: [g10, g11]
    material: steel
    section: deck
  e12:
    type: frame2d
    nodes: [g11, g12]
    material: steel
    section: deck
supports:
  g0: pinned
  g4: [uy]
  g8: [uy]
  g12: [uy]
damping: {type: element-proportional, factor: 0.001, baseline: 1.0}
parameters: {stiffness: each, damping: each, mass: each}
