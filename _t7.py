import numpy as np, scipy.sparse as sp, scipy.sparse.linalg as spla
from tests.oracle.fem import *
ex = np.array([1.875104068711961, 4.694091132974175, 7.854757438237613, 10.99554073487547, 14.13716839104647])**4
def op(K,M,sig,nref):
    A=sp.csc_matrix(K-sig*M); lu=spla.splu(A)
    def mv(b):
        x=lu.solve(b)
        for _ in range(nref): x=x+lu.solve(b-A@x)
        return x
    return spla.LinearOperator(A.shape, matvec=mv, dtype=float)
for ne in (40,80,160,320,640):
    K,M=assemble_system(n_blades=1,n_packets=1,speed=0,n_elements=ne)
    res=[]
    for nref in (0,1,2):
        l=np.sort(spla.eigsh(K.tocsc(),M=M.tocsc(),k=5,sigma=-1.0,OPinv=op(K,M,-1.0,nref))[0])
        res.append(l/ex-1)
    print(ne, *[r[:2] for r in res])
