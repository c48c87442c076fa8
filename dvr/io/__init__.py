"""Files: images, volumes, transfer functions and scenes. Every writer is atomic.

- ``files.py`` — [`atomic_path`][dvr.io.files.atomic_path], [`atomic_write_bytes`][dvr.io.files.atomic_write_bytes];
- ``images.py`` — OpenEXR ([`read_exr`][dvr.io.images.read_exr], [`write_exr`][dvr.io.images.write_exr]), PNG ([`write_png`][dvr.io.images.write_png])
  and tone mapping;
- ``screenshots.py`` — 8/16-bit PNG, JPEG, TIFF as linear floats ([`read_screenshot`][dvr.io.screenshots.read_screenshot]);
- ``paraview_state.py`` — cameras, background and transfer function of ParaView state
  (``.pvsm``) and camera (``.pvcc``) files ([`read_paraview_state`][dvr.io.paraview_state.read_paraview_state]);
- ``volumes.py`` — NRRD, ``.npy`` and Mitsuba ``.vol`` ([`load_volume`][dvr.io.volumes.load_volume]);
  ``vtkfiles.py`` VTK image data (``.vti``, legacy ``.vtk``) and the lazy VTK import;
- ``transfers.py`` — TOML, ParaView JSON and CSV transfer functions
  ([`load_transfer`][dvr.io.transfers.load_transfer], [`save_transfer`][dvr.io.transfers.save_transfer]); ``presets.py`` the ParaView/CSV
  conversions (export with what is lost: [`export_colors`][dvr.io.presets.export_colors]); ``slicer.py`` 3D Slicer
  volume properties (``.vp``, ``presets.xml``: [`read_slicer_preset`][dvr.io.slicer.read_slicer_preset],
  [`write_vp`][dvr.io.slicer.write_vp]);
- ``scene.py`` — scene files ([`load_scene`][dvr.io.scene.load_scene], [`Scene`][dvr.io.scene.Scene]).
"""

from .files import as_path, atomic_path, atomic_write_bytes, existing_file
from .paraview_state import (ParaViewCamera, ParaViewState, read_paraview_camera,
                             read_paraview_state, scene_doc_from_paraview, write_paraview_camera)
from .screenshots import SCREENSHOT_SUFFIXES, Screenshot, read_screenshot, srgb_decode
from .images import (auto_exposure, read_exr, read_exr_channels, srgb_encode, tonemap, write_exr,
                     write_png)
from .presets import (Loss, export_colors, from_paraview, kappa_to_opacity, known_colours,
                      opacity_to_kappa, read_csv, to_paraview, write_csv, write_paraview)
from .slicer import SlicerProperty, read_slicer_preset, read_vp, to_slicer, write_vp
from .scene import Scene, load_scene, read_scene_doc, save_scene, scene_from_dict
from .transfers import TRANSFER_SUFFIXES, load_transfer, read_toml, save_transfer
from .volumes import (VOLUME_SUFFIXES, load_volume, read_npy, read_nrrd, read_vol, read_volume_file,
                      save_vol, write_vol)
from .vtkfiles import VTKMissing, import_vtk, read_vti, read_vtk_legacy

__all__ = ["Loss", "ParaViewCamera", "ParaViewState", "SCREENSHOT_SUFFIXES", "Scene", "Screenshot",
           "SlicerProperty", "TRANSFER_SUFFIXES", "VOLUME_SUFFIXES", "VTKMissing", "as_path",
           "atomic_path", "atomic_write_bytes", "auto_exposure", "existing_file", "export_colors",
           "from_paraview", "import_vtk", "kappa_to_opacity", "known_colours", "load_scene", "load_transfer",
           "load_volume", "opacity_to_kappa", "read_csv", "read_exr", "read_exr_channels",
           "read_npy", "read_nrrd", "read_paraview_camera", "read_paraview_state", "read_scene_doc",
           "read_screenshot", "read_slicer_preset", "read_toml", "read_vol", "read_volume_file",
           "read_vp", "read_vti", "read_vtk_legacy", "save_scene", "save_transfer", "save_vol",
           "scene_doc_from_paraview", "scene_from_dict", "srgb_decode", "srgb_encode",
           "to_paraview", "to_slicer", "tonemap", "write_csv", "write_exr", "write_paraview",
           "write_paraview_camera", "write_png", "write_vol", "write_vp"]
