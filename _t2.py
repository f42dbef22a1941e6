import numpy as np, scipy.linalg as sla, scipy.sparse.linalg as spla, scipy.sparse as sp
from tests.oracle.fem import *
ex = np.array([1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547, 14.13716839104647])**4
for ne in (10,20,40,80,160,320):
    K,M = assemble_system(n_blades=1,n_packets=1,speed=0,n_elements=ne)
    sig=-1.0
    B=(K-sig*M).toarray()
    mu = sla.eigh(M.toarray(), B, eigvals_only=True)[::-1][:5]
    lam_inv = sig+1/mu
    lam_dir = sla.eigh(K.toarray(), M.toarray(), eigvals_only=True)[:5]
    lam_sp, v = spla.eigsh(K.tocsc(), M=M.tocsc(), k=5, sigma=sig)
    print(ne, (lam_dir/ex-1)[[0,2,4]], (lam_inv/ex-1)[[0,2,4]], (np.sort(lam_sp)/ex-1)[[0,2,4]])
