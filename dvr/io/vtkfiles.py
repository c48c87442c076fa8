"""VTK image data files: XML ``.vti`` and legacy ``.vtk`` structured points, and the lazy
import of VTK (the optional ``vtk`` extra).

VTK's image-data points are the voxel centres: the file's ``Origin`` is the centre of the
first voxel, so dvr's origin (the low corner of the voxel cells, ``docs/theory.md``
section 2) is ``origin = Origin − ½·spacing``. The point array runs x fastest, which is a
C-order ``[z, y, x]`` array of shape ``(nz, ny, nx)``. A volume read from VTK is rendered
with dvr's default box (``"cells"``) unless the scene says ``[volume] box = "points"``,
the box VTK, ParaView and 3D Slicer render (the outer voxel centres).
"""

from __future__ import annotations

import contextlib

import numpy as np

from ..errors import bad
from .files import existing_file

__all__ = ["import_vtk", "read_vti", "read_vtk_legacy", "VTK_SUFFIXES", "VTKMissing"]

#: the suffixes read here
VTK_SUFFIXES = (".vti", ".vtk")


class VTKMissing(ImportError, ValueError):
    """VTK is not installed: an ``ImportError`` that is also a ``ValueError``, so that the
    command line reports it as one line (exit status 2) like any other bad input."""


def import_vtk(func: str):
    """The ``vtk`` package, or [`VTKMissing`][dvr.io.vtkfiles.VTKMissing] (``"func(): ..."``) saying how to
    install it."""
    try:
        import vtkmodules.vtkCommonCore  # noqa: F401
        import vtk
    except ImportError as e:
        raise bad(func, "vtk", f"not importable ({e})",
                  "the VTK package, the optional 'vtk' extra: pip install -e '.[vtk]' "
                  "(VTK 9.7 wheels)", VTKMissing) from None
    return vtk


@contextlib.contextmanager
def _quiet(vtk):
    """VTK's own error and warning printing off while a reader runs (we raise instead)."""
    old = vtk.vtkObject.GetGlobalWarningDisplay()
    vtk.vtkObject.GlobalWarningDisplayOff()
    try:
        yield
    finally:
        vtk.vtkObject.SetGlobalWarningDisplay(old)


def _image_arrays(func: str, path, image) -> tuple:
    """``(data, spacing, origin)`` of a ``vtkImageData`` (dvr conventions, module
    docstring); clear errors for no point scalars, several components or a rotated grid."""
    from vtkmodules.util import numpy_support

    nx, ny, nz = image.GetDimensions()
    if min(nx, ny, nz) < 1 or image.GetNumberOfPoints() == 0:
        raise bad(func, "path", str(path), "a VTK image with points (this one is empty)")
    pd = image.GetPointData()
    arr = pd.GetScalars()
    if arr is None:
        names = [pd.GetArrayName(i) for i in range(pd.GetNumberOfArrays())]
        if len(names) == 1:
            arr = pd.GetArray(0)
        else:
            cells = image.GetCellData().GetNumberOfArrays()
            what = (f"point arrays {names} and no active scalars" if names else
                    f"no point data ({cells} cell-data arrays)" if cells else "no data arrays")
            raise bad(func, "path", str(path),
                      f"a VTK image with one scalar point array (the file has {what})")
    if arr.GetNumberOfComponents() != 1:
        raise bad(func, "path", str(path),
                  f"a one-component scalar array (array {arr.GetName()!r} has "
                  f"{arr.GetNumberOfComponents()} components)")
    direction = np.array([[image.GetDirectionMatrix().GetElement(i, j) for j in range(3)]
                          for i in range(3)])
    if not np.allclose(direction, np.eye(3)):
        raise bad(func, "path", str(path), "an axis-aligned VTK image (identity Direction; "
                                           f"this one has {direction.tolist()})")
    sp = np.asarray(image.GetSpacing(), dtype=np.float64)
    if not np.all(np.isfinite(sp) & (sp > 0)):
        raise bad(func, "path", str(path), f"a VTK image with spacing > 0 (it has {sp.tolist()})")
    data = numpy_support.vtk_to_numpy(arr).reshape(nz, ny, nx)
    with np.errstate(over="ignore", invalid="ignore"):
        data = np.ascontiguousarray(data, dtype=np.float32)
    origin = np.asarray(image.GetOrigin(), dtype=np.float64) - 0.5 * sp
    return data, tuple(float(v) for v in sp), tuple(float(v) for v in origin)


def read_vti(path) -> tuple:
    """Read a VTK XML image (``.vti``, ``vtkXMLImageDataReader``) as ``(data, spacing,
    origin)``: float32 ``(nz, ny, nx)`` (not yet checked for NaN), spacing and
    ``origin = Origin − ½·spacing`` (the low corner of the cells) in x, y, z order.

    Errors (``ValueError`` naming the file): not a VTK XML image-data file (another
    dataset type, or not XML), no point scalars, more than one component, a rotated
    (non-identity ``Direction``) grid."""
    f = "read_vti"
    p = existing_file(f, path)
    vtk = import_vtk(f)
    reader = vtk.vtkXMLImageDataReader()
    with _quiet(vtk):
        if not reader.CanReadFile(str(p)):
            raise bad(f, "path", str(path), "a VTK XML ImageData file (<VTKFile type=\"ImageData\">)")
        reader.SetFileName(str(p))
        reader.Update()
    if reader.GetErrorCode() or reader.GetOutput() is None:
        raise bad(f, "path", str(path), "a readable VTK XML ImageData file (VTK reported error "
                                        f"code {reader.GetErrorCode()})")
    return _image_arrays(f, path, reader.GetOutput())


def read_vtk_legacy(path) -> tuple:
    """Read a legacy VTK file holding ``STRUCTURED_POINTS`` (``vtkDataSetReader``) as
    ``(data, spacing, origin)`` like [`read_vti`][dvr.io.vtkfiles.read_vti]. Another dataset type (polydata,
    an unstructured grid, ...) is a ``ValueError`` that names it."""
    f = "read_vtk_legacy"
    p = existing_file(f, path)
    vtk = import_vtk(f)
    reader = vtk.vtkDataSetReader()
    reader.SetFileName(str(p))
    reader.ReadAllScalarsOn()
    with _quiet(vtk):
        kind = reader.ReadOutputType()
        if kind < 0:
            raise bad(f, "path", str(path), "a legacy VTK file (# vtk DataFile header)")
        if not reader.IsFileStructuredPoints():
            names = {0: "POLYDATA", 2: "STRUCTURED_GRID", 3: "RECTILINEAR_GRID",
                     4: "UNSTRUCTURED_GRID"}
            raise bad(f, "path", str(path), "a legacy VTK file of DATASET STRUCTURED_POINTS "
                                            f"(it holds {names.get(kind, f'dataset type {kind}')})")
        reader.Update()
    out = reader.GetOutput()
    if out is None or not out.IsA("vtkImageData"):
        raise bad(f, "path", str(path), "a legacy VTK file of DATASET STRUCTURED_POINTS")
    return _image_arrays(f, path, out)
