"""Studio-scale batches: a manifest of assets and shots, cleaned in chunks on Dask or a render farm.

- :mod:`mocapclean.batch.manifest` -- the TOML manifest, validated.
- :mod:`mocapclean.batch.plan` -- what a batch does: asset preparations, chunks of every shot,
  assemblies, with fingerprints for ``--resume``; the same plan for Dask and the farm.
- :mod:`mocapclean.batch.tasks` -- the tasks, run in workers: they take paths and frame ranges.
- :mod:`mocapclean.batch.dask` -- the batch on Dask distributed.
- :mod:`mocapclean.batch.farm` -- the batch as an Open Job Description job bundle.
"""
