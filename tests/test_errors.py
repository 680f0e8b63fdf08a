"""Every user-facing exception class lives in igl_tubecorr.errors and is a TubecorrError."""

import ast
import inspect
from pathlib import Path

import igl_tubecorr
from igl_tubecorr import errors

PACKAGE = Path(igl_tubecorr.__file__).parent
#: none left (issue 17)
PENDING = set()


def test_every_error_class_is_a_tubecorr_error():
    classes = [v for v in vars(errors).values() if inspect.isclass(v)
               and issubclass(v, Exception) and not issubclass(v, Warning)
               and v.__module__ == errors.__name__]
    assert len(classes) >= 15
    assert all(issubclass(c, errors.TubecorrError) for c in classes)
    # the warnings the library issues live here too, and are not errors
    assert issubclass(errors.ConvergenceWarning, UserWarning)
    assert not issubclass(errors.ConvergenceWarning, errors.TubecorrError)
    assert issubclass(errors.PinchedBoundaryError, errors.NonManifoldError)
    assert issubclass(errors.PinchedBoundaryError, errors.NotATubeError)


def test_no_exception_class_defined_outside_errors():
    outside = []
    for path in PACKAGE.rglob("*.py"):
        if path.name == "errors.py":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef) and node.name.endswith("Error"):
                outside.append(node.name)
    assert set(outside) <= PENDING, sorted(set(outside) - PENDING)


def test_old_import_locations_still_work():
    import igl_tubecorr.bspline as bspline
    import igl_tubecorr.bspline.basis as basis
    import igl_tubecorr.mesh as mesh
    import igl_tubecorr.mesh.check as check
    import igl_tubecorr.meshlab as meshlab
    import igl_tubecorr.meshlab.script as script

    assert bspline.BSplineInputError is basis.BSplineInputError is errors.BSplineInputError
    assert mesh.PinchedBoundaryError is check.PinchedBoundaryError is errors.PinchedBoundaryError
    assert meshlab.FilterScriptError is script.FilterScriptError is errors.FilterScriptError
