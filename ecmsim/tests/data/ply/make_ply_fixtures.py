"""Writes the PLY fixtures in this folder with the `plyfile` package (the files are committed;
rerun only to change them: `pip install plyfile numpy && python make_ply_fixtures.py`).

Each file holds the same 5 points so the Rust tests can check every variant decodes identically.
"""
import numpy as np
from plyfile import PlyData, PlyElement

XYZ = np.array([[0.0, 0.0, 50.0], [1.5, -2.25, 48.0], [-10.0, 3.0, 60.5], [7.0, 7.0, 45.0], [0.125, 0.5, 55.0]])
RGB = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [12, 34, 56], [200, 100, 50]], dtype=np.uint8)


def vertices(coord_type, extra=(), colour=""):
    """The 5 points; ``colour`` prefixes the colour names (``diffuse_``: older MeshLab)."""
    r, g, b = (colour + c for c in ("red", "green", "blue"))
    fields = [("x", coord_type), ("y", coord_type), ("z", coord_type)]
    fields += [(name, t) for name, t, _ in extra if name in ("nx", "ny", "nz")]
    fields += [(r, "u1"), (g, "u1"), (b, "u1")]
    fields += [(name, t) for name, t, _ in extra if name not in ("nx", "ny", "nz")]
    v = np.empty(len(XYZ), dtype=fields)
    v["x"], v["y"], v["z"] = XYZ[:, 0], XYZ[:, 1], XYZ[:, 2]
    v[r], v[g], v[b] = RGB[:, 0], RGB[:, 1], RGB[:, 2]
    for name, _, value in extra:
        v[name] = value
    return v


def write(name, v, text=False, byte_order="<", faces=False):
    elements = [PlyElement.describe(v, "vertex")]
    if faces:
        f = np.array([([0, 1, 2],), ([2, 3, 4],)], dtype=[("vertex_indices", "i4", (3,))])
        elements.append(PlyElement.describe(f, "face"))
    PlyData(elements, text=text, byte_order=byte_order, comments=["written by plyfile"]).write(name)


write("ascii_float.ply", vertices("f4"), text=True)
write("binary_le_float.ply", vertices("f4"))
write("binary_be_double.ply", vertices("f8"), byte_order=">")
# Open3D's convention: double coordinates, normals before the colour, binary little-endian.
write("open3d_double_normals.ply", vertices("f8", [("nx", "f8", 0.0), ("ny", "f8", 0.0), ("nz", "f8", 1.0)]))
# Older MeshLab and several scanners name the colours diffuse_red/green/blue.
write("meshlab_diffuse_colors.ply", vertices("f4", [("nx", "f4", 0.0), ("ny", "f4", 0.0), ("nz", "f4", 1.0)], "diffuse_"))
write("extra_alpha_faces.ply", vertices("f4", [("alpha", "u1", 255), ("confidence", "f4", 0.5)]), faces=True)

# Bad inputs.
no_color = np.empty(2, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4")])
no_color["x"], no_color["y"], no_color["z"] = 1, 2, 3
write("bad_no_color.ply", no_color, text=True)
nan = vertices("f4")
nan["y"][3] = np.nan
write("bad_nan.ply", nan)
int_color = np.empty(2, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("red", "f4"), ("green", "u1"), ("blue", "u1")])
write("bad_float_red.ply", int_color, text=True)
with open("binary_le_float.ply", "rb") as f:
    data = f.read()
with open("bad_truncated.ply", "wb") as f:
    f.write(data[: len(data) - 20])
with open("bad_header.ply", "wb") as f:
    f.write(b"ply\nformat binary_little_endian 1.0\nelement vertex 5\nproperty floot x\nend_header\n")
