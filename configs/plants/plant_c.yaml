# plant_c: a plant that differs from thesis_rig (see README.md in this folder); SI units
plant:
  params:
    m: 27.6
    k: 18411.5
    Fs_pos: 292.5
    Fs_neg: 292.5
    Fk_pos: 312.0
    Fk_neg: 286.0
    f_v: 26.0
    Cv: 0.000318689
    Ch: 1.8e-14
