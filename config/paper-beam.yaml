# The paper's steel cantilever (Fig. 3): 1 m, 10 Euler–Bernoulli frame elements, consistent
# mass, clamped at n0. Undamped baseline (C = 0) with damping basis C_n = 1e-3·K_n, so that
# gamma_n adds gamma_n·1e-3·K_n (the paper's true model has gamma_4 = 5).
name: paper-beam
nodes:
  n0: [0.0, 0.0]
  n1: [0.1, 0.0]
  n2: [0.2, 0.0]
  n3: [0.3, 0.0]
  n4: [0.4, 0.0]
  n5: [0.5, 0.0]
  n6: [0.6, 0.0]
  n7: [0.7, 0.0]
  n8: [0.8, 0.0]
  n9: [0.9, 0.0]
  n10: [1.0, 0.0]
materials:
  steel: {E: 2.05e11, density: 7860.0}
sections:
  bar: {A: 1.25e-3, I: 2.604e-7}   # 25 mm x 50 mm, bending about the 25 mm axis
elements:
  e1: {type: frame2d, nodes: [n0, n1], material: steel, section: bar}
  e2: {type: frame2d, nodes: [n1, n2], material: steel, section: bar}
  e3: {type: frame2d, nodes: [n2, n3], material: steel, section: bar}
  e4: {type: frame2d, nodes: [n3, n4], material: steel, section: bar}
  e5: {type: frame2d, nodes: [n4, n5], material: steel, section: bar}
  e6: {type: frame2d, nodes: [n5, n6], material: steel, section: bar}
  e7: {type: frame2d, nodes: [n6, n7], material: steel, section: bar}
  e8: {type: frame2d, nodes: [n7, n8], material: steel, section: bar}
  e9: {type: frame2d, nodes: [n8, n9], material: steel, section: bar}
  e10: {type: frame2d, nodes: [n9, n10], material: steel, section: bar}
supports: {n0: fixed}
damping: {type: element-proportional, factor: 1.0e-3, baseline: 0.0}
parameters: {stiffness: each, damping: each, mass: each}
