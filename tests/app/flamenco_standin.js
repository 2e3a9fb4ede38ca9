// A small stand-in of Flamenco Manager's job compiler, enough to compile a job type script
// with Node: the globals Flamenco gives a script (author.Task, author.Command, frameChunker,
// path, print, alert, formatTimestampLocal) as Flamenco defines them
// (internal/manager/job_compilers: author.go, js_globals.go, path.go), the job object
// (settings, created, addTask) and the Manager's settings handling (defaults filled in,
// required settings checked).
//
//   node flamenco_standin.js JOB_TYPE.js SETTINGS.json      -> the authored tasks as JSON
//
// frameChunker is a port of JSFrameChunker: ranges in "A-B" or Blender's "A..B" notation,
// comma separated, each frame once, sorted, cut into chunks of at most chunkSize frames, each
// chunk written back as ranges ("1-4", "9,10,20,21": two frames are listed, not ranged).
"use strict";
const fs = require("fs");
const nodePath = require("path");
const vm = require("vm");

function invalid(range, message) {
    return new Error(`invalid range "${range}": ${message}`);
}

function frameRangeExplode(frameRange) {
    const frames = new Set();
    const text = frameRange.split("..").join("-");
    for (const part of text.split(",")) {
        const startEnd = part.split("-");
        const parse = (s) => {
            const t = s.trim();
            if (!/^[+-]?\d+$/.test(t)) {
                throw invalid(frameRange, part);
            }
            return parseInt(t, 10);
        };
        if (startEnd.length === 1) {
            frames.add(parse(startEnd[0]));
        } else if (startEnd.length === 2) {
            const a = parse(startEnd[0]), b = parse(startEnd[1]);
            for (let f = a; f <= b; f++) {
                frames.add(f);
            }
        } else {
            throw invalid(frameRange, part);
        }
    }
    return Array.from(frames).sort((x, y) => x - y);
}

function frameRangeMerge(frames) {
    const ranges = [];
    const append = (from, to) => {
        if (from === to) {
            ranges.push(String(from));
        } else if (from + 1 === to) {
            ranges.push(String(from), String(to));
        } else {
            ranges.push(`${from}-${to}`);
        }
    };
    let start = frames[0], prev = frames[0];
    for (const f of frames) {
        if (f > prev + 1) {
            append(start, prev);
            start = f;
        }
        prev = f;
    }
    append(start, prev);
    return ranges.join(",");
}

function frameChunker(frameRange, chunkSize) {
    const text = String(frameRange).trim();
    if (!text) {
        throw invalid(frameRange, "empty range");
    }
    if (!(chunkSize >= 1)) {
        throw new Error(`invalid chunk size, must be positive number: ${chunkSize}`);
    }
    const frames = frameRangeExplode(text);
    if (!frames.length) {
        throw invalid(frameRange, "empty range");
    }
    const chunks = [];
    for (let i = 0; i < frames.length; i += chunkSize) {
        chunks.push(frameRangeMerge(frames.slice(i, i + chunkSize)));
    }
    return chunks;
}

class AuthoredTask {
    constructor(name, type) {
        this.name = name;
        this.type = type;
        this.priority = 50;
        this.commands = [];
        this.dependencies = [];
    }
    addCommand(cmd) { this.commands.push(cmd); }
    addDependency(task) { this.dependencies.push(task.name); }
}

const author = {
    Task: (name, type) => new AuthoredTask(name, type),
    Command: (type, parameters) => ({ type, parameters }),
};

const path = {
    join: (...p) => nodePath.posix.join(...p),
    dirname: (p) => nodePath.posix.dirname(p),
    basename: (p) => nodePath.posix.basename(p),
    stem: (p) => nodePath.posix.parse(p).name,
};

function main() {
    const [script, settingsFile] = process.argv.slice(2);
    const ctx = vm.createContext({
        author, frameChunker, path,
        print: (...a) => console.error("print:", ...a),
        alert: (...a) => console.error("alert:", ...a),
        formatTimestampLocal: (d) => d.toISOString().slice(0, 19).replace("T", "_").replace(/:/g, ""),
    });
    vm.runInContext(fs.readFileSync(script, "utf8") + "\n;this.JOB_TYPE = JOB_TYPE;", ctx,
                    { filename: script });
    const given = JSON.parse(fs.readFileSync(settingsFile, "utf8"));
    const settings = {};
    for (const s of ctx.JOB_TYPE.settings) {
        if (s.key in given) {
            settings[s.key] = given[s.key];
        } else if ("default" in s) {
            settings[s.key] = s.default;
        }
        if (s.required && (settings[s.key] === undefined || settings[s.key] === "")) {
            throw new Error(`setting "${s.key}" is required`);
        }
    }
    const job = {
        name: "test job", type: "ptree-glyphs", priority: 50, created: new Date(0), settings,
        tasks: [],
        addTask(t) { this.tasks.push(t); },
    };
    ctx.compileJob(job);
    process.stdout.write(JSON.stringify(job.tasks, null, 1) + "\n");
}

try {
    main();
} catch (e) {
    process.stderr.write(`job compilation failed: ${e.message || e}\n`);
    process.exit(1);
}
