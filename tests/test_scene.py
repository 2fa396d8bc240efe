"""Scene generation: noise, meshes and winding, terrain, columns, wave maps, materials, defaults."""


import numpy as np
import pytest
from PIL import Image

from softpond.passes import Fragments
from softpond.scene import SceneError, Water, default_scene
from softpond.scene.materialmaps import SKY_DEFAULTS, material_textures
from softpond.scene.mesh import face_normals, grid_mesh, prism_mesh, sky_dome, vertex_normals, water_mesh
from softpond.scene.noise import fbm, fbm_image, gradient_noise, lattice_gradients
from softpond.scene.objects import COLUMNS, columns_mesh
from softpond.scene.terrain import TERRAIN_EXTENT, height_at, load_heightmap, procedural_heights, terrain_mesh
from softpond.scene.wavemaps import WAVE_MAP_PARAMS, wave_maps, wave_normals
from softpond.shading import materials
from softpond.shading.uniforms import frame_uniforms

W = 2.0  # the default water height


@pytest.fixture(scope="module")
def scene():
    return default_scene()


# ---------------------------------------------------------------------------- noise


def test_gradient_noise_tiles_exactly():
    g = lattice_gradients((5, 3), seed=7)
    rng = np.random.default_rng(0)
    x = rng.integers(-400, 400, 500) / 64.0  # dyadic: x + period is exact
    y = rng.integers(-400, 400, 500) / 64.0
    a = gradient_noise(x, y, g)
    assert np.array_equal(a, gradient_noise(x + 5.0, y, g))
    assert np.array_equal(a, gradient_noise(x, y - 3.0, g))
    assert np.array_equal(fbm(x, y, (5, 3), 7), fbm(x + 10.0, y + 6.0, (5, 3), 7))


def test_gradient_noise_zero_on_lattice_and_bounded():
    g = lattice_gradients((4, 4), seed=1)
    i, j = np.meshgrid(np.arange(-4, 8), np.arange(-4, 8))
    assert np.all(gradient_noise(i, j, g) == 0.0)  # gradient noise vanishes at lattice points
    x = np.linspace(0, 4, 257)
    v = gradient_noise(x[None, :], x[:, None], g)
    assert np.all(np.abs(v) <= 1.0 + 1e-12) and v.std() > 0.1


def test_fbm_image_is_one_period():
    img = fbm_image(64, 32, 4, seed=3, octaves=3)
    xs = (np.arange(64) * (4 / 64) + 4.0)[None, :]  # one period further in x and in y
    ys = (np.arange(32) * (2 / 32) + 2.0)[:, None]
    assert img.shape == (32, 64)
    assert np.array_equal(img, fbm(xs, ys, (4, 2), 3, octaves=3))


def test_noise_deterministic_and_seeded():
    a = lattice_gradients((8, 8), seed=11)
    assert np.array_equal(a, lattice_gradients((8, 8), seed=11))
    assert not np.array_equal(a, lattice_gradients((8, 8), seed=12))
    assert np.allclose(np.hypot(a[..., 0], a[..., 1]), 1.0)


# ---------------------------------------------------------------------------- meshes, winding


def test_grid_first_triangle_is_clockwise_from_above():
    m = grid_mesh(2, 2, 0.0, 0.0, 1.0, 1.0)
    p = m.positions[m.indices[0]]
    assert np.array_equal(p[:, [0, 2]], [[0, 0], [0, 1], [1, 1]])  # (x0,z0) -> (x0,z1) -> (x1,z1)
    assert np.allclose(face_normals(m.positions, m.indices), [[0, 1, 0], [0, 1, 0]])


def test_grid_uv_and_normals():
    h = np.add.outer(np.arange(3) * 0.5, np.arange(4) * 1.0)  # slopes: dh/dx = 1, dh/dz = 0.5
    m = grid_mesh(4, 3, -1.0, 2.0, 1.0, 1.0, h)
    uv = m.attributes["uv"]
    assert np.array_equal(uv[0], [0, 1]) and np.array_equal(uv[-1], [1, 0])  # v grows towards -z
    assert np.allclose(m.attributes["normal"], np.array([-1, 1, -0.5]) / 1.5, atol=1e-6)
    assert np.allclose(vertex_normals(m.positions, m.indices), m.attributes["normal"], atol=1e-6)


def test_water_mesh_is_the_demo_grid():
    m = water_mesh(Water(height=3.5))
    assert m.positions.shape == (128 * 128, 3) and m.indices.shape == (2 * 127 * 127, 3)
    assert np.all(m.positions[:, 1] == 3.5) and m.material == "water"
    assert np.array_equal(m.positions.min(0)[[0, 2]], [-63.5, -63.5])
    assert np.array_equal(m.positions.max(0)[[0, 2]], [63.5, 63.5])
    assert np.array_equal(np.unique(np.diff(np.unique(m.positions[:, 0]))), [1.0])
    assert m.attributes["uv"].min() == 0.0 and m.attributes["uv"].max() == 1.0
    assert np.all(m.attributes["normal"] == [0, 1, 0])
    assert np.all(face_normals(m.positions, m.indices)[:, 1] > 0)


def test_prism_faces_point_outward():
    m = prism_mesh((3.0, -2.0), 2.0, -1.0, 10.0, sides=7, top_radius=1.5)
    fn = face_normals(m.positions, m.indices)
    c = m.positions[m.indices].mean(axis=1).astype(np.float64) - [3.0, 0.0, -2.0]
    c[:, 1] = 0.0
    side = fn[:, 1] < 0.99 * np.linalg.norm(fn, axis=1)
    assert np.all((fn[side] * c[side]).sum(1) > 0)  # sides face away from the axis
    assert np.all(fn[~side][:, 1] > 0) and (~side).sum() == 7  # the cap faces up
    assert np.allclose(np.linalg.norm(m.attributes["normal"], axis=1), 1.0, atol=1e-6)


def test_sky_dome_is_clockwise_from_inside():
    m = sky_dome(100.0, stacks=6, slices=8)
    fn = face_normals(m.positions, m.indices)
    c = m.positions[m.indices].mean(axis=1)
    assert np.all((fn * c).sum(1) < 0)  # front faces look inwards
    assert np.allclose(np.linalg.norm(m.attributes["direction"], axis=1), 1.0, atol=1e-6)
    assert m.cull == "none" and m.material == "sky"


# ---------------------------------------------------------------------------- terrain, columns


def test_terrain_has_basin_shore_and_hills():
    h = procedural_heights()
    x = np.linspace(TERRAIN_EXTENT[0], TERRAIN_EXTENT[2], h.shape[1])
    r = np.hypot(x[None, :], x[:, None])
    assert h.shape == (129, 129) and h.dtype == np.float32
    assert h[r < 30].max() < W - 1.0  # the basin: well below the water
    assert h[r < 10].max() < W - 4.0
    assert h[r > 64].min() > W + 1.0  # land beyond the water grid's reach...
    t = np.linspace(-63.5, 63.5, 128)  # ...and over the whole edge of the 127 x 127 water grid
    for xs, zs in ((t, t * 0 - 63.5), (t, t * 0 + 63.5), (t * 0 - 63.5, t), (t * 0 + 63.5, t)):
        assert height_at(h, TERRAIN_EXTENT, xs, zs).min() > W + 1.0
    inside = (np.abs(x[None, :]) < 63.5) & (np.abs(x[:, None]) < 63.5)
    assert 0.3 < (h[inside] < W).mean() < 0.8  # visible shores inside the water grid
    assert h[r > 100].max() > W + 25.0  # hills further out


def test_terrain_face_normals_point_up():
    m = terrain_mesh(procedural_heights())
    fn = face_normals(m.positions, m.indices)
    assert np.all(fn[:, 1] > 0)
    n = m.attributes["normal"]
    assert np.all(n[:, 1] > 0) and np.allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)


def test_height_at_matches_vertices():
    h = procedural_heights()
    xs = np.linspace(-128, 128, 129)
    assert np.allclose(height_at(h, TERRAIN_EXTENT, xs[[5, 64, 128]], xs[[0, 77, 3]]), h[[0, 77, 3], [5, 64, 128]])


def test_generators_are_deterministic():
    a = procedural_heights.__wrapped__()
    b = procedural_heights.__wrapped__()
    assert a.tobytes() == b.tobytes()
    assert wave_normals(64, 4, 3, 9, 0.3).tobytes() == wave_normals(64, 4, 3, 9, 0.3).tobytes()
    t1, t2 = material_textures.__wrapped__(32), material_textures.__wrapped__(32)
    assert all(t1[k].packed.tobytes() == t2[k].packed.tobytes() for k in t1)


def test_columns_cross_the_water_plane():
    h = procedural_heights()
    m = columns_mesh(h, TERRAIN_EXTENT)
    assert m.material == "column" and 3 <= len(COLUMNS) <= 5
    near_shore = 0
    for x, z, r0, _, _ in COLUMNS:
        mine = np.hypot(m.positions[:, 0] - x, m.positions[:, 2] - z) <= r0 + 1e-3
        y = m.positions[mine, 1]
        assert y.min() < height_at(h, TERRAIN_EXTENT, x, z) < W  # stands in the pond, base in the floor
        assert 10.0 <= y.max() - W <= 25.0
        near_shore += height_at(h, TERRAIN_EXTENT, x, z) > W - 3.0
    assert near_shore >= 1


def test_load_heightmap_bit_depths_and_orientation(tmp_path):
    a = np.zeros((4, 5), np.uint16)
    a[0] = 65535  # image top row = the +z edge
    Image.fromarray(a).save(tmp_path / "h16.png")
    Image.fromarray((a // 257).astype(np.uint8)).save(tmp_path / "h8.png")
    for name in ("h16.png", "h8.png"):
        h = load_heightmap(tmp_path / name, -2.0, 10.0)
        assert h.shape == (4, 5) and np.all(h[-1] == 10.0) and np.all(h[:-1] == -2.0)


@pytest.mark.parametrize("kind", ["rgb", "text", "missing", "tiny"])
def test_load_heightmap_bad_files_name_the_file(tmp_path, kind):
    p = tmp_path / f"bad_{kind}.png"
    if kind == "rgb":
        Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p)
    elif kind == "text":
        p.write_text("not a png")
    elif kind == "tiny":
        Image.fromarray(np.zeros((1, 4), np.uint8)).save(p)
    with pytest.raises(SceneError, match=f"bad_{kind}.png"):
        load_heightmap(p, 0.0, 1.0)


# ---------------------------------------------------------------------------- wave maps


def test_wave_maps_are_unit_tileable_normals():
    maps = wave_maps()
    assert len(maps) == 2 and len(WAVE_MAP_PARAMS) == 2
    decoded = []
    for t in maps:
        c = t.levels[0]
        assert c.shape == (256, 256, 3) and c.dtype == np.float32 and t.nlevels > 1
        n = c.astype(np.float64) * 2.0 - 1.0
        assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-6)
        assert n[..., 2].min() > 0.5 and 0.02 < np.abs(n[..., 0]).mean() < 0.5
        for axis in (0, 1):  # crossing the wrap seam is no rougher than crossing any other line
            d = np.abs(np.diff(c, axis=axis, append=np.take(c, [0], axis=axis))).mean(axis=(1 - axis, 2))
            assert d[-1] <= d[:-1].max()
        decoded.append(n)
    assert not np.allclose(decoded[0], decoded[1])


def test_wave_normals_follow_the_slope_sign():
    n = wave_normals(64, 2, 1, 5, 0.3) * 2 - 1
    h = fbm_image(64, 64, 2, 5, 1)
    du = np.roll(h, -1, 1) - np.roll(h, 1, 1)
    dv = np.roll(h, -1, 0) - np.roll(h, 1, 0)
    big = np.abs(du) > 1e-3
    assert np.all(np.sign(n[..., 0][big]) == -np.sign(du[big]))  # x tilts down-slope along u
    big = np.abs(dv) > 1e-3
    assert np.all(np.sign(n[..., 1][big]) == -np.sign(dv[big]))  # y along v (rows)


# ---------------------------------------------------------------------------- materials


def shade(material, frag, scene):
    """The material's NumPy shader with the frame's records, as a pass shades it."""
    return materials.shade(material, frag, scene, None, frame_uniforms(scene, 0.0, scene.render.size))


def _frag(p: int, rng, y=None):
    n = rng.normal(size=(p, 3)).astype(np.float32)
    n[:, 1] = np.abs(n[:, 1]) + 0.1
    pos = rng.uniform(-60, 60, size=(p, 3)).astype(np.float32)
    if y is not None:
        pos[:, 1] = y
    d = rng.uniform(-0.01, 0.01, size=(p, 2)).astype(np.float32)
    attributes = {
        "normal": n * 3.0,  # not renormalized by the rasterizer
        "uv": rng.uniform(-1, 2, size=(p, 2)).astype(np.float32),
        "direction": rng.normal(size=(p, 3)).astype(np.float32),
    }
    return Fragments(np.arange(p), pos, attributes, {"uv": d}, {"uv": d[:, ::-1].copy()}, (p, 1))


@pytest.mark.parametrize("material", ["terrain", "column", "sky"])
def test_materials_finite_nonnegative(scene, material):
    rng = np.random.default_rng(1)
    out = shade(material, _frag(500, rng), scene)
    assert out.shape == (500, 3) and out.dtype == np.float32
    assert np.all(np.isfinite(out)) and out.min() >= 0.0 and out.max() > 0.05
    assert shade(material, _frag(0, rng), scene).shape == (0, 3)


def test_terrain_floor_is_darker_mud(scene):
    rng = np.random.default_rng(2)
    f = _frag(200, rng)
    f.attributes["normal"][:] = [0.0, 1.0, 0.0]
    f.position[:, 1] = W + 0.5
    beach = shade("terrain", f, scene)
    f.position[:, 1] = W - 5.0
    floor = shade("terrain", f, scene)
    assert np.all(floor.sum(1) < 0.8 * beach.sum(1))


def test_terrain_is_lit_by_the_light(scene):
    f = _frag(2, np.random.default_rng(3), y=W + 5.0)
    f.attributes["uv"][1] = f.attributes["uv"][0]
    f.dx["uv"][1], f.dy["uv"][1] = f.dx["uv"][0], f.dy["uv"][0]
    f.attributes["normal"][:] = [[0.0, 1.0, 0.0], [0.0, 1.0, 3.0]]  # the second faces the light (dir 0,-1,-3)
    lit = shade("terrain", f, scene)
    assert np.all(lit[1] > lit[0])


def test_sky_gradient_and_haze(scene):
    d = np.array([[0, 1, 0], [1, 0.001, 0], [0, -1, 0], [1, -1, 1]], np.float32)
    out = shade("sky", Fragments(np.arange(4), d * 5000, {"direction": d}, {}, {}, (4, 1)), scene)
    zenith, horizon = out[0], out[1]
    assert zenith[2] - zenith[0] > horizon[2] - horizon[0]  # bluer up high
    assert np.allclose(out[2:], SKY_DEFAULTS["haze"], atol=1e-6)


def test_unknown_material_is_refused(scene):
    with pytest.raises(ValueError, match="water"):
        shade("water", _frag(1, np.random.default_rng(0)), scene)


# ---------------------------------------------------------------------------- default scene


def test_default_scene_contents(scene):
    assert [m.name for m in scene.meshes] == ["terrain", "columns", "sky", "water"]
    assert {"sand", "grass", "rock", "stone", "clouds"} <= set(scene.textures)
    assert scene.water.wave_map0 is not None and scene.water.wave_map1 is not None
    for m in scene.meshes:
        assert m.positions.dtype == np.float32 and m.indices.dtype == np.int32
        assert m.indices.min() >= 0 and m.indices.max() < len(m.positions)
        assert all(a.dtype == np.float32 and len(a) == len(m.positions) for a in m.attributes.values())
    eye = np.array(scene.camera.eye)
    assert eye[1] > height_at(scene.terrain_height, scene.terrain_extent, eye[0], eye[2]) + 5.0
    sky = scene.meshes[2]
    assert np.linalg.norm(sky.positions - eye, axis=1).max() < scene.camera.far


def test_default_scene_is_cached_and_identical(scene):
    again = default_scene()
    # cached, not rebuilt: the same read-only arrays, in new Mesh objects
    assert again.meshes[0] is not scene.meshes[0] and again.meshes[0].positions is scene.meshes[0].positions
    for a, b in zip(scene.meshes, again.meshes):
        assert a.positions.tobytes() == b.positions.tobytes() and a.indices.tobytes() == b.indices.tobytes()
    assert not scene.meshes[0].positions.flags.writeable  # shared cache: read-only


def test_default_scene_overrides():
    s = default_scene(water=Water(height=1.0), columns=False, sky={"haze": (0.1, 0.2, 0.3)})
    assert [m.name for m in s.meshes] == ["terrain", "sky", "water"]
    assert np.all(s.meshes[-1].positions[:, 1] == 1.0)
    assert s.sky["haze"] == (0.1, 0.2, 0.3) and s.sky["zenith"] == SKY_DEFAULTS["zenith"]
    flat = default_scene(terrain_heights=np.zeros((5, 7), np.float32), columns=False)
    assert flat.meshes[0].positions.shape == (35, 3) and flat.terrain_height.shape == (5, 7)


def test_columns_left_out_where_the_ground_is_high():
    assert "columns" not in [m.name for m in default_scene(terrain_heights=np.full((5, 5), 30.0, np.float32)).meshes]
    low = default_scene(terrain_heights=np.full((5, 5), -3.0, np.float32)).meshes
    assert low[1].name == "columns" and low[1].positions[:, 1].min() == np.float32(-4.5)


def test_textures_may_be_given_as_arrays():
    # default_scene(textures={"sand": ndarray}) failed with AttributeError: 'width'
    from softpond.texture import Texture

    rng = np.random.default_rng(9)
    rgb = rng.random((16, 8, 3), dtype=np.float32)
    as_array = default_scene(textures={"sand": rgb, "rock": (rgb * 255).astype(np.uint8)[..., 0]})
    as_texture = default_scene(textures={"sand": Texture(rgb, mipmaps=True)})
    assert np.array_equal(as_array.textures["sand"].levels[-1], as_texture.textures["sand"].levels[-1])
    assert as_array.textures["rock"].channels == 3
    for bad, error in (("sand.png", TypeError), (np.zeros((4, 4, 2)), TypeError), (np.full((4, 4, 3), 2.0), ValueError),
                       (np.zeros((4, 4, 3), complex), TypeError)):
        with pytest.raises(error, match="textures\\['sand'\\]"):
            default_scene(textures={"sand": bad})


def test_transform_points_f32_is_the_float64_transform_rounded_once():
    """The passes' one-pass clip-space transform gives the bits of ``transform_points`` then
    ``astype(float32)``: the same sums in the same order (scales from 1e-5 to 1e5)."""
    from softpond import linalg

    rng = np.random.default_rng(1)
    for k in range(20):  # small ones on one thread, the last two in parallel chunks
        p = (rng.normal(size=(500 if k < 18 else 20000 + k, 3)) * 10.0 ** rng.uniform(-5, 5)).astype(np.float32)
        m = rng.normal(size=(4, 4)) * 10.0 ** rng.uniform(-3, 3)
        want = linalg.transform_points(p, m).astype(np.float32)
        assert linalg.transform_points_f32(p, m).tobytes() == want.tobytes()
    with pytest.raises(ValueError, match="points"):
        linalg.transform_points_f32(np.zeros((3, 4), np.float32), np.eye(4))


def test_a_frozen_mesh_keeps_its_derived_arrays_and_a_changed_one_does_not():
    """Bounds and attribute tables are kept only while the mesh's arrays are the same
    read-only ones: a writeable array, or a new one, gives a fresh result."""
    from softpond.passes import attribute_table

    m = grid_mesh(3, 3, 0.0, 0.0, 1.0, 1.0, 2.0)
    assert attribute_table(m)[0] is not attribute_table(m)[0]  # writeable arrays: never kept
    for a in (m.positions, m.indices, *m.attributes.values()):
        a.flags.writeable = False
    t = attribute_table(m)[0]
    assert attribute_table(m)[0] is t and not t.flags.writeable
    lo, hi = m.bounds
    moved = m.positions + np.float32(5.0)
    moved.flags.writeable = False
    m.positions = moved
    assert attribute_table(m)[0] is not t and np.array_equal(attribute_table(m)[0][:, :3], moved)
    assert np.array_equal(m.bounds[0], lo + 5.0) and np.array_equal(m.bounds[1], hi + 5.0)


def test_a_read_only_view_of_a_writeable_array_is_not_frozen():
    """A read-only view still changes with its writeable base: such a mesh keeps nothing."""
    from softpond.passes import attribute_table

    m = grid_mesh(3, 3, 0.0, 0.0, 1.0, 1.0, 2.0)
    base = m.positions
    view = base.view()
    view.flags.writeable = False
    m.positions = view
    for a in (m.indices, *m.attributes.values()):
        a.flags.writeable = False
    before = attribute_table(m)[0]
    base += np.float32(1.0)
    assert np.array_equal(attribute_table(m)[0][:, :3], before[:, :3] + 1.0)
