import numpy as np, sys
d = np.load(sys.argv[1]); v, ts = d["v"], d["ts"]
rs = []
for p in range(v.shape[0]):
  T = v[p, 2, :, 2]; y = v[p, 2, :, 1]
  c = np.polyfit(T - T.mean(), y, 4); r = y - np.polyval(c, T - T.mean()); rs.append(r.std())
print("u_x-line dthd residual rms (deg 4) per base point:", np.round(np.array(rs) * 1e4, 2), "e-4; median", np.median(rs))
