"""The real populations the slow tests run on (files under ../shared/data)."""

from __future__ import annotations

#: the descending colon in five bodies (../shared/data/README.md): two tubes,
#: one closed shape to puncture and two two-wall files (largest component)
DESCENDING = [
    "EdinGCA_3D_00020/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00060/large-intestine-DSJ-SF-.vtk",
    "EdinGCA_3D_00090/large_intestine_DSJ-SF-.vtk",
    "HuBMAPVHF_3D_00080/large-intestine-Descending.vtk",
    "HuBMAPVHM_3D_00070/large-intestine-Descending.vtk",
]
