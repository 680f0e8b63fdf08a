"""Safe writing of result files and folders.

Every file the library writes goes through :func:`atomic_path`: the content is
written to a temporary file in the same folder and renamed over the target
only once complete, so an interrupted or failed run never leaves a
half-written or corrupted output. :class:`AtomicBatch` extends that to a
group of files (all of them or none).

A folder a command writes (``correspond``, ``parametrize``, ``filter``) is an
:class:`OutputFolder`:

- it is **locked** for the run (:class:`FolderLock`, ``.tubecorr.lock``): a
  second run on the same folder refuses at once and names the process holding
  it; a lock left by a process that is gone is taken over, with a warning;
- the run records every file it writes in ``manifest.json`` *before* writing
  it, so at any moment the manifest lists every file of ours in the folder;
- an existing non-empty folder is refused unless ``overwrite`` (or
  ``resume``); then only files the manifest lists are replaced or removed, and
  the run refuses, naming them, if the places it writes hold anything else;
- no input of the run is ever written, replaced or deleted.

A folder read back (``CorrespondenceResult.load``, ``evaluate``, ``fit``) is
*input*: :func:`check_plain_name`, :func:`read_npz` and :func:`read_json`
validate its names, arrays and files with one-line errors.

Finally, :func:`output_names` is the one rule that names output files after
input files, for every command.
"""

from igl_tubecorr._io.atomic import AtomicBatch, atomic_path, write_json, write_npz, write_text
from igl_tubecorr._io.folder import (
    DERIVED,
    MANIFEST_FORMAT,
    MANIFEST_NAME,
    OutputFolder,
    read_manifest,
    record_outputs,
    same_path,
)
from igl_tubecorr._io.lock import LOCK_NAME, FolderLock
from igl_tubecorr._io.names import (
    check_plain_name,
    check_relative_path,
    file_safe,
    output_names,
    unique,
)
from igl_tubecorr._io.optnames import cli_option_names, option_name
from igl_tubecorr._io.read import check_arrays, read_json, read_npz

__all__ = [
    "AtomicBatch",
    "DERIVED",
    "FolderLock",
    "LOCK_NAME",
    "MANIFEST_FORMAT",
    "MANIFEST_NAME",
    "OutputFolder",
    "atomic_path",
    "check_arrays",
    "check_plain_name",
    "check_relative_path",
    "cli_option_names",
    "file_safe",
    "option_name",
    "output_names",
    "read_json",
    "read_manifest",
    "read_npz",
    "record_outputs",
    "same_path",
    "unique",
    "write_json",
    "write_npz",
    "write_text",
]
