"""``replay batch``: whole mission archives, estimated segment by segment on Dask (docs/batch.md).

* :mod:`replay.batch.segments` — data runs between gaps, segments with overlap, durations;
* :mod:`replay.batch.tasks` — one segment on a worker: read its slice, estimate, write;
* :mod:`replay.batch.catalogue` — ``segments.parquet`` and ``seams.parquet``;
* :mod:`replay.batch.stitch` — ``timeline.mcap``: each instant from the segment in which it lies
  farthest from an edge, the attitude jump at every seam;
* :mod:`replay.batch.run` — the driver: plan, cluster, progress, catalogue, stitching.
"""
