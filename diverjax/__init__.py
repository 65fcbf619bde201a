"""diverjax: hierarchical learning control of a simulated 3-D platform diver.

Floors, each importing only from the ones below it:
``physics`` -> ``bank`` -> ``dive`` -> ``configs`` -> ``run`` -> ``trainers``,
with ``sharding`` (device meshes) beneath them all.

Recursive least squares and the least-squares fits are solved in float32, where
TF32 matmuls make RLS diverge, so the one precision setting of the project lives
here and applies to every program built after ``import diverjax``.
"""
import jax

jax.config.update("jax_default_matmul_precision", "highest")
