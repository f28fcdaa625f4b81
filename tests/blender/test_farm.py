"""Render farms: the Flamenco job type (compiled by node with Flamenco's job-compiler API
stubbed) and split-frame rendering: tiles rendered with border + crop, as the job's
tasks say, merged by tools/merge_tiles.py, equal the full frame exactly."""
import json
import shlex
import shutil
import subprocess

import bpy
import numpy as np
import pytest

from blender_util import (add_camera, add_plane, configure_vpl, diffuse_material, read_exr, reset_blender,
                          set_resolution)
from tools import merge_tiles
from tools.devenv import REPO, load_addon

JOB_TYPE = REPO / "flamenco" / "vpl_render.js"
NODE = shutil.which("node")
needs_node = pytest.mark.skipif(NODE is None, reason="node is not installed")

# Flamenco's job-compiler globals (author, path, frameChunker, ...), enough to run
# compileJob and print the tasks it authors as JSON.
HARNESS = r"""
const vm = require("vm"), fs = require("fs"), nodePath = require("path").posix;
const [script, settingsJson] = process.argv.slice(2);
function frameChunker(frames, size) {
    const all = [];
    for (const part of String(frames).split(",")) {
        const [a, b] = part.trim().split("-").map(Number);
        for (let f = a; f <= (isNaN(b) ? a : b); f++) all.push(f);
    }
    const chunks = [];
    for (let k = 0; k < all.length; k += size) {
        const c = all.slice(k, k + size);
        chunks.push(c.length > 1 ? `${c[0]}-${c[c.length - 1]}` : `${c[0]}`);
    }
    return chunks;
}
const author = {
    Task: (name, type) => ({ name, type, commands: [], dependencies: [],
        addCommand(c) { this.commands.push(c); }, addDependency(t) { this.dependencies.push(t.name); } }),
    Command: (name, parameters) => ({ name, parameters }),
};
const path = { join: nodePath.join, dirname: nodePath.dirname, basename: nodePath.basename,
               stem: (p) => nodePath.parse(p).name };
const job = { settings: JSON.parse(settingsJson), created: "2024-01-02T03:04:05Z", tasks: [],
              addTask(t) { this.tasks.push(t); } };
const context = vm.createContext({ author, path, frameChunker, job, print: () => {},
                                   formatTimestampLocal: () => "2024-01-02_030405" });
vm.runInContext(fs.readFileSync(script, "utf8") + "\ncompileJob(job);", context);
process.stdout.write(JSON.stringify({ settings: job.settings, tasks: job.tasks.map(
    (t) => ({ name: t.name, type: t.type, commands: t.commands, dependencies: t.dependencies })) }));
"""


def compile_job(tmp_path, **settings):
    harness = tmp_path / "harness.js"
    harness.write_text(HARNESS)
    base = dict(frames="1-5", chunk_size=2, tiles_x=1, tiles_y=1, render_output_root="/render",
                add_path_components=0, render_output_path=str(tmp_path / "out" / "{timestamp}" / "frame_######"),
                blendfile="/shared/shot.blend", format="OPEN_EXR_MULTILAYER", image_file_extension=".exr")
    result = subprocess.run([NODE, str(harness), str(JOB_TYPE), json.dumps({**base, **settings})],
                            capture_output=True, text=True, timeout=60)
    if result.returncode:
        raise RuntimeError(result.stderr or "node failed")   # a thrown message is in node's report
    return json.loads(result.stdout)


@needs_node
def test_job_type_is_valid_javascript():
    result = subprocess.run([NODE, "--check", str(JOB_TYPE)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


@needs_node
def test_frame_chunks_render_with_the_engine_named_after_the_blend_file(tmp_path):
    job = compile_job(tmp_path)
    assert [t["name"] for t in job["tasks"]] == ["render-1-2", "render-3-4", "render-5"]
    output = str(tmp_path / "out" / "2024-01-02_030405" / "frame_######")
    assert job["settings"]["render_output_path"] == output
    for task in job["tasks"]:
        (command,) = task["commands"]
        assert command["name"] == "blender-render" and command["parameters"]["blendfile"] == "/shared/shot.blend"
        args = command["parameters"]["args"]
        assert args[:2] == ["-E", "VPL_RENDER"]    # after the blend file: a worker without the engine fails
        assert args[args.index("--render-output") + 1] == output
    assert job["tasks"][0]["commands"][0]["parameters"]["args"][-2:] == ["--render-frame", "1..2"]


@needs_node
def test_a_split_job_needs_exr_and_the_merge_script(tmp_path):
    with pytest.raises(RuntimeError, match="OpenEXR"):
        compile_job(tmp_path, tiles_x=2, format="PNG", merge_script="/x/merge_tiles.py")
    with pytest.raises(RuntimeError, match="merge_script"):
        compile_job(tmp_path, tiles_x=2)
    with pytest.raises(RuntimeError, match="images"):
        compile_job(tmp_path, format="FFMPEG")


def tile_scene():
    """An asymmetric scene with direct, global and local light, at a size the tiles do not divide."""
    scene = reset_blender()
    set_resolution(scene, 30, 20)
    add_plane(scene, size=4.0, material=diffuse_material((0.8, 0.8, 0.8)))
    wall = add_plane(scene, size=4.0, location=(1.2, 0.0, 1.0), material=diffuse_material((0.8, 0.2, 0.1), "Red"),
                     name="Wall")
    wall.rotation_euler = (0.0, 1.5708, 0.0)
    lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
    lamp.data.energy = 150.0
    lamp.location = (-0.4, 0.5, 1.5)
    scene.collection.objects.link(lamp)
    add_camera(scene, (0.0, -2.5, 2.5), (0.8, 0.0, 0.0), lens=30.0)
    configure_vpl(scene, auto_samples=False, local_clamp=0.0, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=48, vpl_passes=2, max_bounces=2, seed=5, use_local=True,
                  local_tile_size=4)
    image_settings = scene.render.image_settings
    if hasattr(image_settings, "media_type"):
        image_settings.media_type = "MULTI_LAYER_IMAGE"
    image_settings.file_format = "OPEN_EXR_MULTILAYER"
    image_settings.color_depth = "32"
    return scene


def run_render_task(scene, command):
    """What a worker's `blender -b shot.blend <args>` does, over the bpy module."""
    args = command["parameters"]["args"]
    assert args[:2] == ["-E", "VPL_RENDER"]
    scene.render.engine = args[1]
    exec(args[args.index("--python-expr") + 1], {})   # the border, as Blender runs it
    scene.render.filepath = args[args.index("--render-output") + 1]
    scene.render.use_file_extension = args[args.index("--use-extension") + 1] == "1"
    frame = int(args[args.index("--render-frame") + 1])
    scene.frame_start = scene.frame_end = frame   # `-f N` renders a one-frame animation
    bpy.ops.render.render(animation=True, scene=scene.name)
    return scene.render.frame_path(frame=frame)


@pytest.fixture(scope="module", params=["LIGHT_TRACING", "REJECTION"])
def split_render(request, tmp_path_factory):
    """A frame rendered as the 4 x 3 tile tasks of a split job and merged by its merge
    task, and the same frame rendered whole: (merged, full) {part: pixels}."""
    if NODE is None:
        pytest.skip("node is not installed")
    tmp_path = tmp_path_factory.mktemp(request.param)
    load_addon()
    job = compile_job(tmp_path, frames="3", tiles_x=4, tiles_y=3, merge_script=str(REPO / "tools" / "merge_tiles.py"))
    renders, (merge_task,) = job["tasks"][:-1], job["tasks"][-1:]
    assert len(renders) == 12 and merge_task["name"] == "merge-3"
    assert merge_task["dependencies"] == [t["name"] for t in renders]

    scene = tile_scene()
    scene.vpl.distribution = request.param
    written = [run_render_task(scene, task["commands"][0]) for task in renders]
    (merge_command,) = merge_task["commands"]
    args = merge_command["parameters"]["args"]
    assert merge_command["name"] == "exec" and args[:4] == ["-b", "--factory-startup", "--python",
                                                             str(REPO / "tools" / "merge_tiles.py")]
    script_args = args[args.index("--") + 1:]
    assert script_args[-12:] == written   # the merge reads exactly the files the tiles wrote
    assert merge_tiles.main(script_args) == 0
    merged = read_exr(script_args[script_args.index("--output") + 1])

    scene.render.use_border = False
    scene.render.filepath = str(tmp_path / "full_")
    bpy.ops.render.render(animation=True, scene=scene.name)
    full = read_exr(scene.render.frame_path(frame=3))
    assert sorted(full) == sorted(merged) and len(full) >= 4   # every pass
    assert full["ViewLayer.Combined"][..., :3].mean() > 0
    return merged, full


def test_split_frame_tiles_merge_into_the_full_frame(split_render):
    """Every pixel lands where it belongs and every pass is pixel-stable: the merged
    tiles equal the full frame bit for bit."""
    merged, full = split_render
    for name, image in full.items():
        assert merged[name].dtype == image.dtype and merged[name].shape == image.shape
        np.testing.assert_array_equal(merged[name], image, err_msg=name)


def test_merge_refuses_tiles_that_do_not_form_a_grid(tmp_path, capsys):
    from blender_util import write_exr
    for name, shape in (("a", (4, 5, 4)), ("b", (4, 6, 4)), ("c", (3, 5, 4)), ("d", (4, 6, 4))):
        write_exr(tmp_path / f"{name}.exr", np.zeros(shape, np.float32))
    tiles = [str(tmp_path / f"{n}.exr") for n in "abcd"]
    assert merge_tiles.main(["--tiles-x", "2", "--tiles-y", "2", "--output", str(tmp_path / "m.exr"), *tiles]) == 1
    assert "not one border grid" in capsys.readouterr().err
    assert not (tmp_path / "m.exr").exists()
    # A consistent grid merges; single-part RGBA files keep their channels.
    write_exr(tmp_path / "c.exr", np.ones((4, 5, 4), np.float32))
    assert merge_tiles.main(["--tiles-x", "2", "--tiles-y", "2", "--output", str(tmp_path / "m.exr"), *tiles]) == 0
    merged = read_exr(tmp_path / "m.exr")[""]
    assert merged.shape == (8, 11, 4)
    assert merged[:4, :5].min() == 1.0 and merged[4:].max() == 0.0   # tile c: row 1 (top), column 0


def test_readme_documents_the_worker_install_and_the_job_type():
    readme = (REPO / "README.md").read_text()
    assert "extension install-file" in readme and "flamenco/vpl_render.js" in readme
    assert "merge_tiles.py" in readme
    for line in readme.splitlines():
        if line.strip().startswith("blender ") and " -b " in f" {line} " and ".blend" in line:
            words = shlex.split(line.strip())
            blend = next(i for i, w in enumerate(words) if w.endswith(".blend"))
            assert "-E" in words[blend:], line   # -E after the blend file in every example
