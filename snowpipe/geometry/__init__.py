"""USD geometry shared by the simulation and the renderer, so what collides is what is drawn.

- ``snowpipe.geometry.walker``: the one walk over a composed stage (``walk_gprims``): which
  prims are drawn, tessellated once per prototype prim, with their placements to world.
- ``snowpipe.geometry.tessellate``: the one tessellator, gprim -> local triangles, plus the
  render-only shading normals.

``snowpipe.ingest`` turns a walk into collision triangles; ``render.usdscene`` into Mitsuba
meshes. Nothing here imports the rest of the simulation, so ``render/`` may import it.
"""
