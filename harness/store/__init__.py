"""The results store: one folder per run, every file written atomically.

`folder` knows a run folder's files, keys and states (`RunFolder`, `find_runs`, the sweep
manifest); `identity` what config.json records and when a stored run is the run asked for;
`files` is the one place that writes (and where the reliability tests inject crashes).
Nothing here imports the rest of the harness.
"""

from harness.store.files import (
    StoreWriteError,
    atomic_write,
    csv_text,
    make_folder,
    read_json,
    write_json,
)
from harness.store.folder import (
    ENDED,
    EVAL_COLUMNS,
    MANIFEST,
    STATES,
    TRAIN_COLUMNS,
    RunBusy,
    RunFolder,
    RunLock,
    RunRecord,
    find_runs,
    manifest_entry,
    now,
    read_manifest,
    records,
    run_dir,
    update_manifest,
)
from harness.store.identity import (
    FORMAT_VERSION,
    check_compatible,
    config_differences,
    extend_budget,
    provenance,
)

__all__ = [
    "ENDED",
    "EVAL_COLUMNS",
    "FORMAT_VERSION",
    "MANIFEST",
    "STATES",
    "TRAIN_COLUMNS",
    "RunBusy",
    "RunFolder",
    "RunLock",
    "RunRecord",
    "StoreWriteError",
    "atomic_write",
    "check_compatible",
    "config_differences",
    "csv_text",
    "extend_budget",
    "find_runs",
    "make_folder",
    "manifest_entry",
    "now",
    "provenance",
    "read_json",
    "read_manifest",
    "records",
    "run_dir",
    "update_manifest",
    "write_json",
]
