// SPDX-License-Identifier: GPL-3.0-or-later
//
// Flamenco job type "PTree Glyphs": the ptree_addon batch over a frame range, one task per
// chunk of frames, each task one Blender run of the batch:
//
//   {blender} {blenderArgs} FILE.blend --python-exit-code 1 -P {ptree_addon}/batch.py --
//       --object Smoke --frames 1-8 --velocity-frames 1-48 --workers 1 \
//       --points .../glyphs_####.npz ...
//
// Install: copy this file into the `scripts` folder next to the flamenco-manager executable
// (`python -m ptree_addon.app.farm.flamenco SCRIPTS_DIR` does it) and restart the Manager; define
// the two-way variable `ptree_addon` (the add-on's folder on each platform) in
// flamenco-manager.yaml. Frames already complete (the manifest beside the outputs) are skipped,
// so a re-queued job redoes only what is missing. The settings with `eval` are filled in by
// Flamenco's Blender add-on from the scene being submitted.

const JOB_TYPE = {
    label: "PTree Glyphs",
    description: "Glyphs through a volume sequence, frame by frame: points (.npz) and/or a render per frame",
    settings: [
        // what to scatter
        { key: "frames", type: "string", required: true,
          eval: "f'{C.scene.frame_start}-{C.scene.frame_end}'",
          description: "Frames to do, e.g. '1-48' or '1-10,20-25'" },
        { key: "chunk_size", type: "int32", default: 4, propargs: {min: 1, max: 1000},
          description: "Frames per task: one Blender run does them in a row" },
        { key: "volume_object", type: "string",
          eval: "C.active_object.name if C.active_object and C.active_object.type == 'VOLUME' else ''",
          description: "The volume object of the submitted file (its sequence settings pick each frame's file)" },
        { key: "volume", type: "string", subtype: "file_path", default: "",
          description: "Or one file of a numbered OpenVDB sequence (fluid_data_0001.vdb), instead of the object" },
        { key: "count", type: "int32", default: 100000, propargs: {min: 1},
          description: "Glyphs per frame" },
        { key: "seed", type: "int32", default: 0, propargs: {min: 0},
          description: "Seed of the point pattern (the same in every frame: glyphs move coherently)" },
        { key: "extra_args", type: "string", default: "",
          description: "More batch options, e.g. \"--orient VECTOR --glyph CONE\"" },
        // what to write (# = the frame's digits)
        { key: "points_output", type: "string", subtype: "hashed_file_path", default: "",
          description: "Each frame's points and attributes, e.g. '/render/shot/glyphs_####.npz'" },
        { key: "render_output", type: "string", subtype: "hashed_file_path", default: "",
          description: "A picture per frame, e.g. '/render/shot/glyphs_####.png'" },
        // where things are on the workers
        { key: "ptree_batch", type: "string", default: "{ptree_addon}/batch.py",
          description: "The add-on's batch.py on the workers ({ptree_addon}: a Manager variable)" },
        { key: "blender_cmd", type: "string", default: "{blender}", visible: false },
        { key: "blendfile", type: "string", required: true, visible: false,
          description: "The submitted .blend file" },
    ]
};

function compileJob(job) {
    const settings = job.settings;
    const base = batchArgs(settings);
    const chunks = frameChunker(settings.frames, settings.chunk_size);
    for (const chunk of chunks) {
        const task = author.Task(`ptree-glyphs-${chunk}`, "blender");
        task.addCommand(author.Command("blender-render", {
            exe: settings.blender_cmd,
            exeArgs: "{blenderArgs}",
            argsBefore: [],
            blendfile: settings.blendfile,
            // the batch runs the chunk in Blender's own process (--workers 1): Flamenco is the
            // farm, one task per worker; a frame that fails makes the task fail (exit 1); its
            // velocities difference against the whole job's frames, whatever the chunking
            args: ["--python-exit-code", "1", "-P", settings.ptree_batch, "--"]
                .concat(base, ["--frames", chunk, "--velocity-frames", settings.frames,
                               "--workers", "1"]),
        }));
        job.addTask(task);
    }
    print(`PTree Glyphs: ${chunks.length} task(s) for frames ${settings.frames}`);
}

// The batch's options common to every task.
function batchArgs(settings) {
    const args = [];
    if (settings.volume) {
        args.push("--volume", settings.volume, "--sequence");
    } else if (settings.volume_object) {
        args.push("--object", settings.volume_object);
    } else {
        throw "PTree Glyphs needs a volume: the active volume object or a sequence file";
    }
    if (!settings.points_output && !settings.render_output) {
        throw "PTree Glyphs writes nothing: give the points output, the render output or both";
    }
    args.push("--count", String(settings.count), "--seed", String(settings.seed));
    if (settings.points_output) {
        args.push("--points", settings.points_output);
    }
    if (settings.render_output) {
        args.push("--render", settings.render_output);
    }
    return args.concat(splitArgs(settings.extra_args || ""));
}

// Split a command line the way a POSIX shell splits words (quotes and backslashes), without
// running anything.
function splitArgs(text) {
    const words = [];
    let word = null, quote = null;
    for (let i = 0; i < text.length; i++) {
        const c = text[i];
        if (quote) {
            if (c === quote) {
                quote = null;
            } else if (c === "\\" && quote === '"' && i + 1 < text.length) {
                word += text[++i];
            } else {
                word += c;
            }
        } else if (c === "'" || c === '"') {
            quote = c;
            word = word === null ? "" : word;
        } else if (c === "\\" && i + 1 < text.length) {
            word = (word === null ? "" : word) + text[++i];
        } else if (/\s/.test(c)) {
            if (word !== null) {
                words.push(word);
                word = null;
            }
        } else {
            word = (word === null ? "" : word) + c;
        }
    }
    if (quote) {
        throw `unbalanced ${quote} in the extra arguments: ${text}`;
    }
    if (word !== null) {
        words.push(word);
    }
    return words;
}
