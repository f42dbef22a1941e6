import numpy as np, time
from tests.oracle.fem import *
for a,b in TABLE2_TAPERS:
    t=time.time()
    c1 = reference_case(a,b, levels=(20,40,80)); t1=time.time()-t
    c2 = reference_case(a,b, levels=(40,80,160)); t2=time.time()-t-t1
    f1=np.array(c1["frequencies"]); f2=np.array(c2["frequencies"]); e1=np.array(c1["error_estimate"]); e2=np.array(c2["error_estimate"])
    x2=np.array(c2["extrapolation_change"])
    print(a,b,f"{t1:.1f}s {t2:.1f}s", "orders", c1["observed_order_min"], c2["observed_order_min"])
    d=np.abs(f1-f2)/f1
    print(" rel diff max", d.max(), "e1 rel max", (e1/f1).max(), "e2 rel max", (e2/f2).max(), "x2 rel max", (x2/f2).max())
    print(" diff/e1 max", (np.abs(f1-f2)/e1).max())
