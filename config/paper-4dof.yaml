# The paper's 4-DOF mass–spring–damper chain (Fig. 1): element n joins mass n−1 and mass n,
# element e1 joins mass m1 to the ground; C = 0.01·K (proportional, so real baseline modes).
name: paper-4dof
nodes:
  m1: [1.0, 0.0]
  m2: [2.0, 0.0]
  m3: [3.0, 0.0]
  m4: [4.0, 0.0]
elements:
  e1: {type: spring, nodes: [m1], dof: ux, k: 1.0, c: 0.01}
  e2: {type: spring, nodes: [m1, m2], dof: ux, k: 1.0, c: 0.01}
  e3: {type: spring, nodes: [m2, m3], dof: ux, k: 1.0, c: 0.01}
  e4: {type: spring, nodes: [m3, m4], dof: ux, k: 1.0, c: 0.01}
masses: {m1: 5.0, m2: 10.0, m3: 10.0, m4: 5.0}
# Every spring, dashpot and mass is its own updating parameter: alpha/gamma keyed e1…e4,
# beta keyed by the mass's node m1…m4 (the paper's β_n belongs to mass n).
parameters: {stiffness: each, damping: each, mass: each}
