"""A cache of preprocessed agent-centric samples, prepared in parallel and loaded lazily.

Layout of a cache (``<out>/<key>/``)::

    config.json           what the key was computed from (written first, for people)
    shard-00000.npz       samples of the units of shard 0 (uncompressed, memory-mappable)
    shard-00000.json      that shard's counts; its presence marks the shard complete
    ...
    manifest.json         written last, once every shard is complete

The key is a digest of the :class:`~ontrack.data.samples.SampleConfig`, the
:class:`ReaderOptions`, the list of source files with their sizes and modification times, the
shard size and :data:`FORMAT_VERSION`, so a changed setting or a touched file never reuses a stale
cache. Sources are split into *units* (one scenario pickle, one Argoverse 2 scenario or log
directory, one synthetic scene); consecutive units form a shard. ``shard_index`` / ``num_shards``
let independent jobs prepare the shards ``k`` with ``k % num_shards == shard_index`` into the same
directory; whichever job finds every shard complete writes the manifest.

Every file is written to a temporary name and moved into place with :func:`os.replace`, the shard
``.npz`` before its ``.json``: a killed run leaves no half-written shard, and a rerun keeps the
complete shards (checked against the size and SHA-256 their ``.json`` records) and redoes the rest.
Shards are written byte-for-byte deterministically (fixed zip timestamps, sorted members), so a
resumed run produces exactly the files of an uninterrupted one.

Shards hold only plain numpy arrays (no pickled objects) in the compact columns of
:mod:`~ontrack.data.cache.compact` (format 5): map pieces (polyline points, centreline points,
map boundary edges) as world-frame rows stored once per shard and referenced by each sample, moved
into its agent frame when loading exactly as extraction moves them; masks bit-packed, types int8,
masked fields without their zero padding; strings as unicode arrays and the per-sample
``extras`` as JSON (arrays tagged and restored). Every sample reads back bit for bit what was
cut from the source: the writer decodes each one before the shard is written.

Modules: :mod:`~ontrack.data.cache.shards` (the key, the shard arrays, the manifest),
:mod:`~ontrack.data.cache.compact` (the column codecs: what writer and loader share),
:mod:`~ontrack.data.cache.compact_encode` and :mod:`~ontrack.data.cache.compact_decode`
(the columns written, and decoded a batch at a time; their loops in ``_kernels``),
:mod:`~ontrack.data.cache.units` (sources split into units, read into samples),
:mod:`~ontrack.data.cache.prepare` (the writer) and :mod:`~ontrack.data.cache.dataset` (the
reader); :mod:`~ontrack.data.cache.read_cache` keeps the raw sources that commands read as
such caches (the automatic read cache).
"""

from __future__ import annotations

from ontrack.data.cache.dataset import SampleDataset
from ontrack.data.cache.prepare import PrepareResult, prepare_cache
from ontrack.data.cache.read_cache import (
    ReadCacheEntry,
    clear_read_cache,
    default_read_cache_dir,
    list_read_cache,
    read_cache_dir,
)
from ontrack.data.cache.shards import (
    FORMAT_VERSION,
    CacheError,
    cache_key,
    decode_extras,
    encode_extras,
    mmap_npz,
    read_manifest,
    sample_from_arrays,
    samples_from_arrays,
    samples_to_arrays,
    write_npz,
)
from ontrack.data.cache.units import iter_unit_samples, list_units, read_unit
from ontrack.data.formats import SourceFormat
from ontrack.data.readers.registry import ReaderOptions, Unit, is_synthetic_spec

__all__ = [
    "FORMAT_VERSION",
    "CacheError",
    "PrepareResult",
    "ReadCacheEntry",
    "ReaderOptions",
    "SampleDataset",
    "SourceFormat",
    "Unit",
    "cache_key",
    "clear_read_cache",
    "decode_extras",
    "default_read_cache_dir",
    "encode_extras",
    "is_synthetic_spec",
    "iter_unit_samples",
    "list_read_cache",
    "list_units",
    "mmap_npz",
    "prepare_cache",
    "read_cache_dir",
    "read_manifest",
    "read_unit",
    "sample_from_arrays",
    "samples_from_arrays",
    "samples_to_arrays",
    "write_npz",
]
