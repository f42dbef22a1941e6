import numpy as np, time
from tests.oracle.fem import *
ex = np.array([1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547, 14.13716839104647])**4
for ne in (10,20,40,80,160,320,640):
    r = fem_eigenvalues(n_blades=1,n_packets=1,speed=0,n_elements=ne,k=5, solver="sparse")
    d = fem_eigenvalues(n_blades=1,n_packets=1,speed=0,n_elements=ne,k=5, solver="dense") if ne<=320 else r
    print(ne, r/ex-1, np.abs(d/r-1).max())
for lv in ((20,40),(40,80),(80,160),(160,320)):
    v,e = fem_converged(k=5, levels=lv, n_blades=1,n_packets=1,speed=0)
    print(lv, v/np.sqrt(ex)-1, e/v)
