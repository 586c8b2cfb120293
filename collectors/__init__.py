"""Collectors: producers of vopdata datasets (imported as ``vopdata.collectors``).

``vopdata collect NAME`` dispatches through :data:`vopdata.collectors.cli.COLLECTORS`; ``sim``
(:mod:`vopdata.collectors.sim`) is the MuJoCo collector.

The collector contract, which every collector keeps so that the later stages (label, train,
eval, viz) need nothing collector-specific:

1. **Steps.** A collector produces :class:`vopdata.records.StepBatch` instants: ``E`` envs at
   one integer ``time_ns``, with robot-frame scans on the shard's
   :class:`~vopdata.records.ScanGeometry` (beam ``j`` at :func:`vopdata.schema.beam_angles`),
   world-frame robot rows (``ROBOT_*``) and, where it knows them, world-frame obstacle rows
   (``OBS_*``, kinds of :data:`vopdata.kinds.KINDS`; NaN rows for absent obstacles, ``None``
   for data without ground truth).
2. **Shards.** It writes them with :class:`vopdata.io.ShardWriter` (a context manager: a temp
   file, fsync and rename, so a killed collector never leaves a file that looks complete),
   one file per :func:`vopdata.io.shard_name`, passing a
   :class:`vopdata.io.GeneratorInfo` (``collector`` = its registry name, its resolved config as
   JSON-able values, the seed).
3. **Manifest.** After the last shard it calls
   ``vopdata.io.write_manifest(folder, generator=..., groups=...)`` with the same
   ``GeneratorInfo``. ``groups`` maps a shard's file name to its ``group``, a string written into
   that shard's manifest entry: shards whose episodes may continue into each other share one,
   and :func:`vopdata.io.select.split_shards` keeps a group on one side of every train/val
   split. A shard without a group is its own (the default, right for a collector whose
   episodes end inside a shard). The sim collector writes ``chainC`` for every shard of a
   chain of several shards; its manifests from before the field are read through their
   ``chain_shards`` by :func:`vopdata.io.dataset.manifest_groups`, into the same groups.
4. **Determinism and resume.** The same seed and config give the same bytes, whatever the
   worker count; a rerun on the same folder continues where a killed run stopped.
5. **Errors.** Every error a user can cause is a :class:`vopdata.errors.VopdataError` naming the
   file (or flag) and the fix.

Labelling is then ``vopdata.labels.dataset.label_dataset(folder, config=...)``, which a
collector may call itself (``collect sim`` does, unless ``--no-label``). A new collector is a
package here plus one :data:`~vopdata.collectors.cli.COLLECTORS` entry; ``docs/extending.md``
lists the files.
"""

__all__: list[str] = []
