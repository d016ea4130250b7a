# A 6 m x 4 m steel portal frame (shm.simulate.scenarios.portal_frame_document): columns L0-L4 and
# R0-R4 (L0, R0 fixed), beam L4-B1-B2-B3-R4, 4 frame elements per member, 400 kg at each beam
# node; element-proportional damping C_n = 1.5e-4 K_n in the baseline.
name: portal-frame
nodes:
  L0: [0.0, 0.0]
  L1: [0.0, 1.0]
  L2: [0.0, 2.0]
  L3: [0.0, 3.0]
  L4: [0.0, 4.0]
  R0: [6.0, 0.0]
  R1: [6.0, 1.0]
  R2: [6.0, 2.0]
  R3: [6.0, 3.0]
  R4: [6.0, 4.0]
  B1: [1.5, 4.0]
  B2: [3.0, 4.0]
  B3: [4.5, 4.0]
materials:
  steel: {E: 210000000000.0, density: 7850.0}
sections:
  column: {A: 0.012, I: 0.0002}
  beam: {A: 0.008, I: 0.00015}
elements:
  cl1:
    type: frame2d
    nodes: [L0, L1]
    material: steel
    section: column
  cl2:
    type: frame2d
    nodes: [L1, L2]
    material: steel
    section: column
  cl3:
    type: frame2d
    nodes: [L2, L3]
    material: steel
    section: column
  cl4:
    type: frame2d
    nodes: [L3, L4]
    material: steel
    section: column
  cr1:
    type: frame2d
    nodes: [R0, R1]
    material: steel
    section: column
  cr2:
    type: frame2d
    nodes: [R1, R2]
    material: steel
    section: column
  cr3:
    type: frame2d
    nodes: [R2, R3]
    material: steel
    section: column
  cr4:
    type: frame2d
    nodes: [R3, R4]
    material: steel
    section: column
  b1:
    type: frame2d
    nodes: [L4, B1]
    material: steel
    section: beam
  b2:
    type: frame2d
    nodes: [B1, B2]
    material: steel
    section: beam
  b3:
    type: frame2d
    nodes: [B2, B3]
    material: steel
    section: beam
  b4:
    type: frame2d
    nodes: [B3, R4]
    material: steel
    section: beam
supports: {L0: fixed, R0: fixed}
damping: {type: element-proportional, factor: 0.00015, baseline: 1.0}
masses: {L4: 400.0, B1: 400.0, B2: 400.0, B3: 400.0, R4: 400.0}
parameters: {stiffness: each, damping: each, mass: each}
