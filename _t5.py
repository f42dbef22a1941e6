import numpy as np, time
from tests.oracle.fem import *
for a,b in TABLE2_TAPERS[:2]:
    t=time.time()
    c1 = reference_case(a,b)
    c2 = reference_case(a,b, levels=(40,80,160))
    f1=np.array(c1["frequencies"]); f2=np.array(c2["frequencies"]); e1=np.array(c1["error_estimate"]); e2=np.array(c2["error_estimate"])
    x1=np.array(c1["extrapolation_change"])
    print(a,b,time.time()-t, c2["observed_order_min"])
    d=np.abs(f1-f2)/f1
    print("rel diff max", d.max(), np.argmax(d), "e1 rel max", (e1/f1).max(), "e2 rel max", (e2/f2).max())
    print("ratio diff/e1 max", (np.abs(f1-f2)/e1).max(), "ratio diff/max(e1,x1)", (np.abs(f1-f2)/np.maximum(e1,x1)).max())
    print(d[:16])
d = dict(n_blades=6,n_packets=2, n_elements=80, k=30)
a=fem_eigenvalues(solver="dense", **d); s=fem_eigenvalues(solver="sparse", **d)
print("dense vs sparse", np.abs(a/s-1).max())
