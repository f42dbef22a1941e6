import numpy as np, time
from tests.oracle.fem import *
for a,b in TABLE2_TAPERS:
    t=time.time()
    c = reference_case(a,b)
    f=np.array(c["frequencies"]); e=np.array(c["error_estimate"]); x=np.array(c["extrapolation_change"])
    print(a,b, time.time()-t, c["observed_order_min"])
    print(np.round(f[:16],6)); print("rel err max", (e/f).max(), "rel extrap change max", (x/f).max(), np.argmax(x/f))
    print("set tops/bottoms", f[47], f[48], f[95], f[96], f[143])
