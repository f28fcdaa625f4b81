// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco 3 job type for VPL Render. Copy this file into the `scripts` folder next to
// the Flamenco Manager executable and restart the Manager. Workers need the VPL Render
// extension installed (`blender --command extension install-file -r user_default -e
// vpl_render-<version>-<platform>.zip`); every render passes `-E VPL_RENDER` after the
// blend file, so a worker without it fails instead of rendering with EEVEE.
//
// Tiles 1 x 1: frames are rendered in chunks of `chunk_size`, as Flamenco's Simple
// Blender Render. More tiles: each frame is split into tiles_x x tiles_y border renders
// (Crop to Border) on as many workers, and a merge task per frame pastes the tile EXRs
// into the full frame with tools/merge_tiles.py, bit for bit (VPL Render's sampling is
// keyed by full-frame pixel, so a tile renders exactly its part of the whole frame).

const JOB_TYPE = {
    label: "VPL Render",
    description: "Render frames with the VPL Render engine, whole or split into tiles across workers",
    settings: [
        // Settings for artists to determine:
        { key: "frames", type: "string", required: true,
          eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
          evalInfo: { showLinkButton: true, description: "Scene frame range" },
          description: "Frame range to render. Examples: '47', '1-30', '3, 5-10, 47-327'" },
        { key: "chunk_size", type: "int32", default: 1, propargs: { min: 1 }, visible: "submission",
          description: "Number of frames to render in one Blender render task (whole frames only)" },
        { key: "tiles_x", type: "int32", default: 1, propargs: { min: 1, max: 16 }, visible: "submission",
          description: "Split every frame into this many tiles across; 1 with tiles_y 1 renders whole frames" },
        { key: "tiles_y", type: "int32", default: 1, propargs: { min: 1, max: 16 }, visible: "submission",
          description: "Split every frame into this many tiles down" },
        { key: "merge_script", type: "string", subtype: "file_path", required: false, visible: "submission",
          description: "Tiles only: VPL Render's tools/merge_tiles.py as the workers see it (e.g. on the shared storage)" },

        // render_output_root + add_path_components determine the value of render_output_path.
        { key: "render_output_root", type: "string", subtype: "dir_path", required: true, visible: "submission",
          description: "Base directory of where render output is stored. Will have some job-specific parts appended to it" },
        { key: "add_path_components", type: "int32", required: true, default: 0, propargs: { min: 0, max: 32 },
          visible: "submission",
          description: "Number of path components of the current blend file to use in the render output path" },
        { key: "render_output_path", type: "string", subtype: "file_path", editable: false,
          eval: "str(Path(abspath(settings.render_output_root), last_n_dir_parts(settings.add_path_components), jobname, '{timestamp}', '######'))",
          description: "Final file path of where render output will be saved" },

        // Automatically evaluated settings:
        { key: "blendfile", type: "string", required: true, description: "Path of the Blend file to render", visible: "web" },
        { key: "format", type: "string", required: true, eval: "C.scene.render.image_settings.file_format", visible: "web" },
        { key: "image_file_extension", type: "string", required: true, eval: "C.scene.render.file_extension",
          visible: "hidden", description: "File extension used when rendering images" },
    ]
};

const ENGINE = "VPL_RENDER";
// Tiles are merged exactly only from float images that keep every pass.
const TILE_FORMATS = new Set(["OPEN_EXR", "OPEN_EXR_MULTILAYER"]);
const VIDEO_FORMATS = new Set(["FFMPEG", "AVI_RAW", "AVI_JPEG"]);

function compileJob(job) {
    const settings = job.settings;
    if (VIDEO_FORMATS.has(settings.format)) {
        throw `VPL Render jobs render images, not "${settings.format}"`;
    }
    const renderOutput = renderOutputPath(job);
    settings.render_output_path = renderOutput;   // shown as used when the job is inspected later
    const tiles = [settings.tiles_x || 1, settings.tiles_y || 1];
    if (tiles[0] * tiles[1] == 1) {
        for (const task of authorChunkTasks(settings, renderOutput)) {
            job.addTask(task);
        }
        return;
    }
    if (!TILE_FORMATS.has(settings.format)) {
        throw `Tiles are merged from OpenEXR only; set the output format to OpenEXR (MultiLayer keeps every pass), not "${settings.format}"`;
    }
    if (!settings.merge_script) {
        throw "Tiles need merge_script: the path of VPL Render's tools/merge_tiles.py on the workers";
    }
    for (const frame of frameChunker(settings.frames, 1)) {
        const renders = authorTileTasks(settings, renderOutput, frame, tiles);
        const merge = authorMergeTask(settings, renderOutput, frame, tiles, renders);
        for (const task of renders) {
            job.addTask(task);
        }
        job.addTask(merge);
    }
}

// Do field replacement on the render output path.
function renderOutputPath(job) {
    const output = job.settings.render_output_path;
    if (!output) {
        throw "no render_output_path setting!";
    }
    return output.replace(/{([^}]+)}/g, (match, group0) => {
        switch (group0) {
        case "timestamp":
            return formatTimestampLocal(job.created);
        default:
            return match;
        }
    });
}

// A blender-render command: the engine right after the blend file, then `args`.
function renderCommand(settings, args) {
    return author.Command("blender-render", {
        exe: "{blender}",
        exeArgs: "{blenderArgs}",
        argsBefore: [],
        blendfile: settings.blendfile,
        args: ["-E", ENGINE].concat(args),
    });
}

function authorChunkTasks(settings, renderOutput) {
    const tasks = [];
    for (const chunk of frameChunker(settings.frames, settings.chunk_size)) {
        const task = author.Task(`render-${chunk}`, "blender");
        task.addCommand(renderCommand(settings, [
            "--render-output", renderOutput,
            "--render-format", settings.format,
            "--render-frame", chunk.replaceAll("-", ".."),   // Blender's frame range notation
        ]));
        tasks.push(task);
    }
    return tasks;
}

// Python run after the blend file is loaded: border (i/nx .. (i+1)/nx, j/ny .. (j+1)/ny,
// y from the bottom) with Crop to Border. Neighbours compute a shared edge from the same
// expression, so it falls on the same pixel in both.
function borderExpression(i, j, tiles) {
    const [nx, ny] = tiles;
    return "import bpy; r = bpy.context.scene.render; r.use_border = True; r.use_crop_to_border = True; " +
        `r.border_min_x, r.border_max_x = ${i}/${nx}, ${i + 1}/${nx}; ` +
        `r.border_min_y, r.border_max_y = ${j}/${ny}, ${j + 1}/${ny}`;
}

// The tiles of one frame, bottom row first, left to right (the order merge_tiles.py reads).
function tileFiles(renderOutput, frame, tiles) {
    const files = [];
    for (let j = 0; j < tiles[1]; j++) {
        for (let i = 0; i < tiles[0]; i++) {
            files.push({ i: i, j: j, path: framePath(tilePattern(renderOutput, i, j), frame) });
        }
    }
    return files;
}

function tilePattern(renderOutput, i, j) {
    return path.join(path.dirname(renderOutput), "tiles", `tile_y${j}_x${i}_` + path.basename(renderOutput));
}

// Blender's '#' run in an output path, replaced by the zero-padded frame number.
function framePath(pattern, frame) {
    const hashes = /#+/g;
    let last = null, match;
    while ((match = hashes.exec(pattern)) !== null) {
        last = match;
    }
    const number = String(frame);
    if (last === null) {
        return pattern + number.padStart(4, "0");
    }
    return pattern.slice(0, last.index) + number.padStart(last[0].length, "0") + pattern.slice(last.index + last[0].length);
}

function authorTileTasks(settings, renderOutput, frame, tiles) {
    const tasks = [];
    for (const tile of tileFiles(renderOutput, frame, tiles)) {
        const task = author.Task(`render-${frame}-tile-${tile.i}-${tile.j}`, "blender");
        task.addCommand(renderCommand(settings, [
            "--python-expr", borderExpression(tile.i, tile.j, tiles),
            "--render-output", tilePattern(renderOutput, tile.i, tile.j),
            "--render-format", settings.format,
            "--use-extension", "1",
            "--render-frame", String(frame),
        ]));
        tasks.push(task);
    }
    return tasks;
}

function authorMergeTask(settings, renderOutput, frame, tiles, renders) {
    const ext = settings.image_file_extension || ".exr";
    const files = tileFiles(renderOutput, frame, tiles).map((tile) => tile.path + ext);
    const task = author.Task(`merge-${frame}`, "misc");
    task.addCommand(author.Command("exec", {
        exe: "{blender}",
        args: ["-b", "--factory-startup", "--python", settings.merge_script, "--",
               "--tiles-x", String(tiles[0]), "--tiles-y", String(tiles[1]),
               "--output", framePath(renderOutput, frame) + ext].concat(files),
    }));
    for (const render of renders) {
        task.addDependency(render);
    }
    return task;
}
