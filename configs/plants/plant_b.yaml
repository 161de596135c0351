# plant_b: a plant that differs from thesis_rig (see README.md in this folder); SI units
plant:
  params:
    m: 18.0
    k: 20813.0
    Fs_pos: 157.5
    Fs_neg: 157.5
    Fk_pos: 168.0
    Fk_neg: 154.0
    f_v: 14.0
    Cv: 0.000569087
    Ch: 1.6e-14
