import numpy as np
from tests.oracle.fem import *
rng=np.random.default_rng(0)
for a,b in TABLE2_TAPERS:
  for ne in (40,80,160):
    d={**TABLE2_PARAMETERS,"thickness_taper":a,"width_taper":b,"n_elements":ne}
    K,M=assemble_system(**d)
    l0=sparse_lowest(K,M,144,5.0)
    out=[]
    for r in range(3):
        K2=K.copy(); K2.data=K2.data*(1+1.1e-16*rng.standard_normal(K2.data.size)); K2=(K2+K2.T)/2
        l=sparse_lowest(K2,M,144,5.0); out.append(np.abs(np.sqrt(l/l0)-1))
    o=np.max(out,axis=0)
    print(a,b,ne, o[:16].max(), o.max())
