# plant_a: a plant that differs from thesis_rig (see README.md in this folder); SI units
plant:
  params:
    m: 31.2
    k: 12007.5
    Fs_pos: 270.0
    Fs_neg: 270.0
    Fk_pos: 288.0
    Fk_neg: 264.0
    f_v: 24.0
    Cv: 0.000364216
    Ch: 2.5e-14
