"""The publish stage: what a simulated frame becomes on disk.

* ``layout``: the output folder's names (shared with the readers: render, validate, handoff);
* ``vdb``: the frame's level sets (``vdb/snow.NNNN.vdb``) and the snow mesh in stage space;
* ``usd``: the frame layers, the value-clip assembly and the shot layer;
* ``depthmap``: the top-view depth maps (paper Fig. 12);
* ``stats``: ``stats.json`` and its frame records;
* ``queue``: frame i published on a second thread while frame i + 1 simulates.
"""
