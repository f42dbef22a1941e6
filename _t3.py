import numpy as np, time
from tests.oracle.fem import *
ex = np.array([1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547, 14.13716839104647])**4
for ne in (10,20,40,80,160):
    d = fem_eigenvalues(n_blades=1,n_packets=1,speed=0,n_elements=ne,k=5, solver="dense")
    s_ = fem_eigenvalues(n_blades=1,n_packets=1,speed=0,n_elements=ne,k=5, solver="sparse")
    print(ne, d/ex-1, s_/d-1)
for lv in ((20,40),(40,80),(80,160)):
    v,e = fem_converged(k=5, levels=lv, n_blades=1,n_packets=1,speed=0)
    print(lv, v/np.sqrt(ex)-1, e/v)
t=time.time()
for ne in (20,40,80):
  f=fem_frequencies(n_elements=ne, k=20); print(ne, f[:4], time.time()-t)
K,M=assemble_system(n_elements=20)
for sh in (16.0, 16.7, 23.8, 24.0, 36):
    print(sh, count_below(K,M,sh))
