# the Jacobian-row probe (velocity_floor_2026-12-23/probe_fd_jacobian.py) with the width output exact (held-out T's own u_x)
import os, sys
src = open("/work/main/experiments/probes/velocity_floor_2026-12-23/probe_fd_jacobian.py").read()
src = src.replace("upx = np.clip(phid @ Wx, -spec.u_clip, spec.u_clip)",
                  "upx = np.clip(phid @ Wx, -spec.u_clip, spec.u_clip); upx[:, 2] = utrue[:, 2]")
src = src.replace('open(os.path.join(os.path.dirname(__file__), "probe_errors.py"))',
                  'open("/work/main/experiments/probes/velocity_floor_2026-12-23/probe_errors.py")')
exec(src)
