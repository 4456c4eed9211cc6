// videomocap viewer: motion files and forward kinematics, in the browser.
//
// Reads Acclaim ASF/AMC, BVH and the joints JSON that `videomocap capture --joints` writes,
// and computes every frame's joint positions in float64, so a file dropped on the page
// needs no server. The conventions are DESIGN.md's (CMU viewer convention for ASF/AMC):
//   M_k = elementary rotations of bone k's r* dofs, the first applied first
//         (`dof rx ry rz` gives M = Rz Ry Rx); root: its RX RY RZ in the `axis` order;
//   L_k = C_k M_k C_k^T;  R_k = R_parent L_k;  p_k = p_parent + R_k (length_k direction_k);
//   joint `name` = the end of bone `name`; `root` = the root's position; metres, Y up.
// A classic script (no ES module), so the exported report also runs from file://.
// Defines window.VideomocapMotion.
(function (global) {
  "use strict";

  class FormatError extends Error {
    constructor(file, line, message) {
      super(`${file || "<input>"}${line ? ":" + line : ""}: ${message}`);
      this.name = "FormatError";
      this.file = file;
      this.line = line;
    }
  }

  // ---- 3x3 matrices, row-major arrays of 9 numbers ---------------------------------------
  const IDENTITY = [1, 0, 0, 0, 1, 0, 0, 0, 1];

  function mul(a, b) {
    const r = new Array(9);
    for (let i = 0; i < 3; i++) {
      for (let j = 0; j < 3; j++) {
        r[3 * i + j] = a[3 * i] * b[j] + a[3 * i + 1] * b[3 + j] + a[3 * i + 2] * b[6 + j];
      }
    }
    return r;
  }

  function transpose(a) {
    return [a[0], a[3], a[6], a[1], a[4], a[7], a[2], a[5], a[8]];
  }

  function apply(a, v) {
    return [
      a[0] * v[0] + a[1] * v[1] + a[2] * v[2],
      a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
      a[6] * v[0] + a[7] * v[1] + a[8] * v[2],
    ];
  }

  function elementary(axis, angle) {
    const c = Math.cos(angle);
    const s = Math.sin(angle);
    if (axis === "X") return [1, 0, 0, 0, c, -s, 0, s, c];
    if (axis === "Y") return [c, 0, s, 0, 1, 0, -s, 0, c];
    return [c, -s, 0, s, c, 0, 0, 0, 1];
  }

  // Rotations applied in turn, the first first: axes "XYZ" gives Rz Ry Rx.
  function appliedInTurn(axes, angles) {
    let m = IDENTITY;
    for (let i = 0; i < axes.length; i++) m = mul(elementary(axes[i], angles[i]), m);
    return m;
  }

  // Rotations composed as written, the first outermost: BVH's "Z X Y" gives Rz Rx Ry.
  function composedAsWritten(axes, angles) {
    let m = IDENTITY;
    for (let i = 0; i < axes.length; i++) m = mul(m, elementary(axes[i], angles[i]));
    return m;
  }

  function numbers(tokens, file, line, count) {
    const out = tokens.map(Number);
    if ((count !== undefined && out.length !== count) || out.some((x) => !Number.isFinite(x))) {
      const want = count === undefined ? "numbers" : `${count} numbers`;
      throw new FormatError(file, line, `expected ${want}, got "${tokens.join(" ")}"`);
    }
    return out;
  }

  function splitLines(text) {
    return text.split(/\r\n|\r|\n/);
  }

  // ---- ASF ------------------------------------------------------------------------------
  function parseASF(text, file) {
    const lines = splitLines(text);
    let section = null;
    let unitLength = 0.45; // as acclaim.py: CMU's unit when :units has no length
    let angleRadians = false;
    const root = { order: [], axis: "XYZ", position: [0, 0, 0], orientation: [0, 0, 0] };
    const bones = [];
    const children = new Map();
    let bone = null;
    for (let n = 0; n < lines.length; n++) {
      const lineNo = n + 1;
      const line = lines[n].replace(/#.*$/, "").trim();
      if (!line) continue;
      const tokens = line.split(/\s+/);
      const key = tokens[0].toLowerCase();
      if (key.startsWith(":")) {
        section = key;
        if (section === ":name" || section === ":version") section = null;
        continue;
      }
      if (section === ":units") {
        if (key === "length") unitLength = numbers(tokens.slice(1), file, lineNo, 1)[0];
        if (key === "angle") angleRadians = tokens[1].toLowerCase().startsWith("rad");
      } else if (section === ":root") {
        if (key === "order") root.order = tokens.slice(1).map((t) => t.toLowerCase());
        else if (key === "axis") root.axis = tokens[1].toUpperCase();
        else if (key === "position") root.position = numbers(tokens.slice(1), file, lineNo, 3);
        else if (key === "orientation") root.orientation = numbers(tokens.slice(1), file, lineNo, 3);
      } else if (section === ":bonedata") {
        if (key === "begin") {
          bone = { name: null, direction: null, length: 0, axis: [0, 0, 0], axisOrder: "XYZ", dof: [], line: lineNo };
        } else if (key === "end") {
          if (!bone || !bone.name || !bone.direction) {
            throw new FormatError(file, lineNo, "bone without a name or a direction");
          }
          bones.push(bone);
          bone = null;
        } else if (bone) {
          if (key === "name") bone.name = tokens[1];
          else if (key === "direction") bone.direction = numbers(tokens.slice(1), file, lineNo, 3);
          else if (key === "length") bone.length = numbers(tokens.slice(1), file, lineNo, 1)[0];
          else if (key === "axis") {
            bone.axis = numbers(tokens.slice(1, 4), file, lineNo, 3);
            bone.axisOrder = (tokens[4] || "XYZ").toUpperCase();
          } else if (key === "dof") bone.dof = tokens.slice(1).map((t) => t.toLowerCase());
        }
      } else if (section === ":hierarchy") {
        if (key === "begin" || key === "end") continue;
        children.set(tokens[0], (children.get(tokens[0]) || []).concat(tokens.slice(1)));
      }
    }
    if (!bones.length && !root.order.length) throw new FormatError(file, null, "no :root or :bonedata");
    const byName = new Map(bones.map((b) => [b.name, b]));
    // Topological order: walk the hierarchy from the root, children in the order listed.
    const names = ["root"];
    const parents = [-1];
    const stack = [["root", 0]];
    const seen = new Set(["root"]);
    while (stack.length) {
      const [name, index] = stack.shift();
      for (const child of children.get(name) || []) {
        if (!byName.has(child)) throw new FormatError(file, null, `hierarchy names unknown bone "${child}"`);
        if (seen.has(child)) throw new FormatError(file, null, `bone "${child}" has two parents`);
        seen.add(child);
        names.push(child);
        parents.push(index);
        stack.push([child, names.length - 1]);
      }
    }
    const toRadians = angleRadians ? 1 : Math.PI / 180;
    const unitM = 0.0254 / unitLength;
    const joints = names.map((name, j) => {
      if (j === 0) {
        const rotations = root.order.filter((c) => c[0] === "r");
        return {
          name,
          parent: -1,
          direction: [0, 0, 0],
          length: 0,
          C: appliedInTurn(root.axis, root.orientation.map((a) => a * toRadians)),
          dof: root.order,
          rotations,
        };
      }
      const b = byName.get(name);
      if (b.length > 0 && !b.direction.some((x) => x !== 0)) {
        throw new FormatError(file, b.line, `bone "${name}" has a zero direction`);
      }
      return {
        name,
        parent: parents[j],
        // As given, not renormalised (CMU's have 6 digits), as skeleton.py and the CMU viewer.
        direction: b.direction,
        length: b.length * unitM,
        C: appliedInTurn(b.axisOrder, b.axis.map((a) => a * toRadians)),
        dof: b.dof,
      };
    });
    return {
      kind: "acclaim",
      file,
      names,
      parents,
      joints,
      rootAxis: root.axis,
      rootPosition: root.position.map((x) => x * unitM),
      unitM,
      angleRadians,
    };
  }

  // ---- AMC ------------------------------------------------------------------------------
  function parseAMC(text, skeleton, file) {
    const lines = splitLines(text);
    const index = new Map(skeleton.names.map((name, j) => [name, j]));
    let radians = false; // AMC angles are degrees unless the AMC says :RADIANS (as acclaim.py reads them)
    const frames = [];
    let current = null;
    for (let n = 0; n < lines.length; n++) {
      const lineNo = n + 1;
      const line = lines[n].replace(/#.*$/, "").trim();
      if (!line) continue;
      if (line.startsWith(":")) {
        const key = line.toUpperCase();
        if (key.startsWith(":RAD")) radians = true;
        if (key.startsWith(":DEG")) radians = false;
        continue;
      }
      const tokens = line.split(/\s+/);
      if (tokens.length === 1 && /^\d+$/.test(tokens[0])) {
        current = new Map();
        frames.push(current);
        continue;
      }
      if (!current) throw new FormatError(file, lineNo, "bone values before the first frame number");
      const j = index.get(tokens[0]);
      if (j === undefined) throw new FormatError(file, lineNo, `bone "${tokens[0]}" is not in the skeleton`);
      const dof = skeleton.joints[j].dof;
      current.set(j, numbers(tokens.slice(1), file, lineNo, dof.length));
    }
    if (!frames.length) throw new FormatError(file, null, "no frames");
    const angle = radians ? 1 : Math.PI / 180;
    // Per frame, per joint: dof values in radians and metres (a missing bone holds zeros).
    return frames.map((frame) =>
      skeleton.joints.map((joint, j) => {
        const values = frame.get(j) || new Array(joint.dof.length).fill(0);
        return values.map((v, i) => (joint.dof[i][0] === "r" ? v * angle : v * skeleton.unitM));
      }),
    );
  }

  // Joint positions (J x 3, metres, CMU world frame) of one frame of AMC values.
  function acclaimPose(skeleton, values) {
    const J = skeleton.joints.length;
    const R = new Array(J);
    const p = new Array(J);
    for (let k = 0; k < J; k++) {
      const joint = skeleton.joints[k];
      const v = values[k];
      const t = [0, 0, 0];
      let extra = 0;
      const axes = [];
      const angles = [];
      for (let i = 0; i < joint.dof.length; i++) {
        const c = joint.dof[i];
        if (c[0] === "t") t["xyz".indexOf(c[1])] = v[i];
        else if (c[0] === "r") {
          axes.push(c[1].toUpperCase());
          angles.push(v[i]);
        } else if (c === "l") extra = v[i];
      }
      let M;
      if (k === 0) {
        // The root's rotation values are multiplied in the root's `axis` order.
        const order = skeleton.rootAxis;
        M = appliedInTurn(order, order.split("").map((a) => angles[axes.indexOf(a)] || 0));
      } else {
        M = appliedInTurn(axes.join(""), angles);
      }
      const L = mul(mul(joint.C, M), transpose(joint.C));
      if (k === 0) {
        R[0] = L;
        p[0] = [0, 1, 2].map((i) => skeleton.rootPosition[i] + t[i]);
        continue;
      }
      R[k] = mul(R[joint.parent], L);
      const bone = apply(R[k], joint.direction.map((d) => d * (joint.length + extra)));
      const shift = apply(R[k], apply(joint.C, t));
      const q = p[joint.parent];
      p[k] = [q[0] + bone[0] + shift[0], q[1] + bone[1] + shift[1], q[2] + bone[2] + shift[2]];
    }
    return p;
  }

  // ---- BVH ------------------------------------------------------------------------------
  const BVH_UNITS = [
    // (largest rest height, metres per unit, name): a guess from the skeleton's size.
    [3, 1, "m"],
    [60, 0.0254 / 0.45, "CMU ASF units"],
    [Infinity, 0.01, "cm"],
  ];

  function parseBVH(text, file) {
    const tokens = [];
    splitLines(text).forEach((line, n) => {
      for (const t of line.trim().split(/\s+/)) if (t) tokens.push([t, n + 1]);
    });
    let i = 0;
    const next = () => {
      if (i >= tokens.length) throw new FormatError(file, null, "unexpected end of file");
      return tokens[i++];
    };
    const expect = (word) => {
      const [t, line] = next();
      if (t.toUpperCase() !== word) throw new FormatError(file, line, `expected ${word}, got "${t}"`);
    };
    const num = () => {
      const [t, line] = next();
      const x = Number(t);
      if (!Number.isFinite(x)) throw new FormatError(file, line, `expected a number, got "${t}"`);
      return x;
    };
    expect("HIERARCHY");
    const joints = [];
    function joint(parent, isEnd) {
      const [name] = isEnd ? ["", 0] : next();
      expect("{");
      const j = {
        name: isEnd ? `${joints[parent].name}_end` : name,
        parent,
        offset: null,
        channels: [],
      };
      joints.push(j);
      const index = joints.length - 1;
      for (;;) {
        const [t, line] = next();
        const word = t.toUpperCase();
        if (word === "OFFSET") j.offset = [num(), num(), num()];
        else if (word === "CHANNELS") {
          const n = num();
          for (let c = 0; c < n; c++) j.channels.push(next()[0].toLowerCase());
        } else if (word === "JOINT") joint(index, false);
        else if (word === "END") {
          expect("SITE");
          joint(index, true);
        } else if (word === "}") break;
        else throw new FormatError(file, line, `unexpected "${t}" in joint ${j.name}`);
      }
      if (!j.offset) throw new FormatError(file, null, `joint ${j.name} has no OFFSET`);
    }
    expect("ROOT");
    joint(-1, false);
    expect("MOTION");
    expect("FRAMES:");
    const frameCount = num();
    expect("FRAME");
    expect("TIME:");
    const frameTime = num();
    const width = joints.reduce((n, j) => n + j.channels.length, 0);
    const values = new Float64Array(frameCount * width);
    for (let k = 0; k < values.length; k++) values[k] = num();
    if (!(frameTime > 0)) throw new FormatError(file, null, `Frame Time must be > 0, got ${frameTime}`);
    // Units: a guess from the rest pose's height, reported on the page.
    const rest = bvhPose(joints, new Float64Array(width), 0, 1);
    const ys = rest.map((q) => q[1]);
    const height = Math.max(...ys) - Math.min(...ys);
    const [, unitM, unitName] = BVH_UNITS.find(([limit]) => height <= limit);
    return { kind: "bvh", file, joints, frameCount, frameTime, width, values, unitM, unitName };
  }

  // Joint positions (J x 3, metres) of frame `f`: a joint's origin, end sites included.
  // Rotation channels compose as written (the first outermost); a position channel replaces
  // that coordinate of OFFSET (as videomocap.bvh reads it; its writer leaves the root OFFSET 0).
  function bvhPose(joints, values, f, unitM) {
    const width = joints.reduce((n, j) => n + j.channels.length, 0);
    let column = f * width;
    const R = new Array(joints.length);
    const p = new Array(joints.length);
    joints.forEach((j, k) => {
      const t = j.offset.slice();
      const axes = [];
      const angles = [];
      for (const c of j.channels) {
        const v = values[column++];
        if (c.endsWith("position")) t["xyz".indexOf(c[0])] = v;
        else {
          axes.push(c[0].toUpperCase());
          angles.push((v * Math.PI) / 180);
        }
      }
      const local = composedAsWritten(axes.join(""), angles);
      if (j.parent < 0) {
        R[k] = local;
        p[k] = t.map((x) => x * unitM);
      } else {
        const d = apply(R[j.parent], t);
        R[k] = mul(R[j.parent], local);
        p[k] = p[j.parent].map((x, i) => x + d[i] * unitM);
      }
    });
    return p;
  }

  // ---- joints JSON (capture's output) ---------------------------------------------------
  // Bones drawn when the file has no "parents": DESIGN.md's keypoint names.
  const KEYPOINT_BONES = [
    ["pelvis", "left_hip"], ["pelvis", "right_hip"], ["left_hip", "left_knee"],
    ["left_knee", "left_ankle"], ["right_hip", "right_knee"], ["right_knee", "right_ankle"],
    ["left_ankle", "left_heel"], ["left_ankle", "left_big_toe"], ["right_ankle", "right_heel"],
    ["right_ankle", "right_big_toe"], ["left_shoulder", "left_elbow"], ["left_elbow", "left_wrist"],
    ["right_shoulder", "right_elbow"], ["right_elbow", "right_wrist"], ["left_shoulder", "right_shoulder"],
    ["left_hip", "right_hip"], ["left_shoulder", "left_hip"], ["right_shoulder", "right_hip"],
    ["neck", "head_top"], ["neck", "nose"], ["nose", "left_eye"], ["nose", "right_eye"],
    ["left_eye", "left_ear"], ["right_eye", "right_ear"],
  ];

  function parseJointsJSON(text, file) {
    let data;
    try {
      data = typeof text === "string" ? JSON.parse(text) : text;
    } catch (error) {
      throw new FormatError(file, null, `not JSON: ${error.message}`);
    }
    const names = data && data.joint_names;
    if (!Array.isArray(names) || !Array.isArray(data.frames) || !data.frames.length) {
      throw new FormatError(file, null, 'expected {"fps", "joint_names": [...], "frames": [...]}');
    }
    const fps = Number(data.fps);
    if (!(fps > 0)) throw new FormatError(file, null, `"fps" must be > 0, got ${data.fps}`);
    let edges;
    if (Array.isArray(data.parents)) {
      edges = data.parents.map((p, j) => [typeof p === "string" ? names.indexOf(p) : p, j]);
      edges = edges.filter(([p]) => Number.isInteger(p) && p >= 0);
    } else {
      const at = new Map(names.map((n, j) => [n, j]));
      edges = KEYPOINT_BONES.filter(([a, b]) => at.has(a) && at.has(b)).map(([a, b]) => [at.get(a), at.get(b)]);
      if (at.has("neck") && at.has("left_shoulder") && at.has("right_shoulder")) {
        edges.push([at.get("neck"), at.get("left_shoulder")], [at.get("neck"), at.get("right_shoulder")]);
      }
    }
    const J = names.length;
    const T = data.frames.length;
    const native = new Float64Array(T * J * 3).fill(NaN);
    const timestamps = new Float64Array(T);
    data.frames.forEach((frame, f) => {
      timestamps[f] = Number.isFinite(frame.timestamp) ? frame.timestamp : f / fps;
      const joints = frame.joints || {};
      names.forEach((name, j) => {
        const q = joints[name];
        if (Array.isArray(q) && q.length === 3 && q.every((x) => typeof x === "number")) {
          native.set(q, (f * J + j) * 3);
        }
      });
    });
    return { kind: "joints", file, names, edges, fps, native, timestamps };
  }

  // ---- a Motion: what the page draws ----------------------------------------------------
  // {kind, name, names, edges [[a, b]], fps, frameCount, timestamps (s), positions
  //  (Float64Array T*J*3, display frame: metres, Y up), native (same layout, the file's own
  //  frame: the world frame for ASF/AMC and BVH, the camera frame for joints JSON), note}
  function finish(motion) {
    const J = motion.names.length;
    motion.frameCount = motion.timestamps.length;
    motion.jointCount = J;
    motion.jointsAt = (f) => {
      const out = {};
      motion.names.forEach((name, j) => {
        const o = (f * J + j) * 3;
        const q = [motion.native[o], motion.native[o + 1], motion.native[o + 2]];
        out[name] = q.some(Number.isNaN) ? null : q;
      });
      return out;
    };
    return motion;
  }

  function fromAcclaim(asfText, amcText, options = {}) {
    const skeleton = parseASF(asfText, options.asfName || "skeleton.asf");
    const frames = parseAMC(amcText, skeleton, options.amcName || "motion.amc");
    const J = skeleton.names.length;
    const T = frames.length;
    const native = new Float64Array(T * J * 3);
    frames.forEach((values, f) => {
      acclaimPose(skeleton, values).forEach((q, j) => native.set(q, (f * J + j) * 3));
    });
    const fps = options.fps || 120;
    const timestamps = Float64Array.from({ length: T }, (_, f) => f / fps);
    return finish({
      kind: "acclaim",
      name: options.name || options.amcName || "motion",
      names: skeleton.names,
      edges: skeleton.parents.map((p, j) => [p, j]).filter(([p]) => p >= 0),
      fps,
      timestamps,
      native,
      positions: native,
      skeleton,
      note: `ASF/AMC, ${fps} fps`,
    });
  }

  function fromBVH(text, options = {}) {
    const bvh = parseBVH(text, options.name || "motion.bvh");
    const J = bvh.joints.length;
    const T = bvh.frameCount;
    const native = new Float64Array(T * J * 3);
    for (let f = 0; f < T; f++) {
      bvhPose(bvh.joints, bvh.values, f, bvh.unitM).forEach((q, j) => native.set(q, (f * J + j) * 3));
    }
    const fps = 1 / bvh.frameTime;
    return finish({
      kind: "bvh",
      name: options.name || "motion.bvh",
      names: bvh.joints.map((j) => j.name),
      edges: bvh.joints.map((j, k) => [j.parent, k]).filter(([p]) => p >= 0),
      fps,
      timestamps: Float64Array.from({ length: T }, (_, f) => f * bvh.frameTime),
      native,
      positions: native,
      unitM: bvh.unitM,
      note: `BVH, ${fps.toFixed(2)} fps, units taken as ${bvh.unitName}`,
    });
  }

  function fromJointsJSON(text, options = {}) {
    const j = parseJointsJSON(text, options.name || "joints.json");
    // Camera frame (x right, y down, z forward) to the display's Y-up frame: a rotation by
    // 180 degrees about x, so distances (and MPJPE) are unchanged.
    const positions = new Float64Array(j.native.length);
    for (let o = 0; o < positions.length; o += 3) {
      positions[o] = j.native[o];
      positions[o + 1] = -j.native[o + 1];
      positions[o + 2] = -j.native[o + 2];
    }
    return finish({
      kind: "joints",
      name: options.name || "joints.json",
      names: j.names,
      edges: j.edges,
      fps: j.fps,
      timestamps: j.timestamps,
      native: j.native,
      positions,
      note: `joints JSON (camera frame), ${j.fps} fps`,
    });
  }

  // A motion from the server's (or the exported page's) description of one file.
  function fromSource(source) {
    if (source.kind === "acclaim") {
      return fromAcclaim(source.asf, source.amc, {
        fps: source.fps,
        name: source.name,
        asfName: source.asf_name,
        amcName: source.name,
      });
    }
    if (source.kind === "bvh") return fromBVH(source.text, { name: source.name });
    if (source.kind === "joints") return fromJointsJSON(source.text, { name: source.name });
    throw new FormatError(source.name, null, `unknown motion kind "${source.kind}"`);
  }

  // ---- comparing two motions ------------------------------------------------------------
  // DESIGN.md's 17 joints for 3D metrics; other joint sets compare over the names they share.
  const METRIC_JOINTS = [
    "root", "lhipjoint", "rhipjoint", "lfemur", "rfemur", "ltibia", "rtibia", "lfoot", "rfoot",
    "lclavicle", "rclavicle", "lhumerus", "rhumerus", "lradius", "rradius", "lowerneck", "head",
  ];

  function sharedJoints(a, b) {
    const inB = new Map(b.names.map((n, j) => [n, j]));
    const common = a.names.filter((n) => inB.has(n));
    const chosen = METRIC_JOINTS.every((n) => common.includes(n)) ? METRIC_JOINTS : common;
    return chosen.map((n) => [a.names.indexOf(n), inB.get(n)]);
  }

  // The frame of `motion` nearest in time to `t` seconds, or -1 outside its time span.
  function frameAtTime(motion, t) {
    const ts = motion.timestamps;
    const T = ts.length;
    const step = T > 1 ? (ts[T - 1] - ts[0]) / (T - 1) : 1;
    if (t < ts[0] - step / 2 || t > ts[T - 1] + step / 2) return -1;
    let lo = 0;
    let hi = T - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (ts[mid] <= t) lo = mid;
      else hi = mid;
    }
    return Math.abs(ts[hi] - t) < Math.abs(t - ts[lo]) ? hi : lo;
  }

  // Per frame of `a`: mean joint distance (metres) to `b` at the same time; NaN where none.
  function mpjpe(a, b) {
    const pairs = sharedJoints(a, b);
    const out = new Float64Array(a.frameCount).fill(NaN);
    if (!pairs.length) return out;
    for (let f = 0; f < a.frameCount; f++) {
      const g = frameAtTime(b, a.timestamps[f]);
      if (g < 0) continue;
      let sum = 0;
      let n = 0;
      for (const [i, j] of pairs) {
        const oa = (f * a.jointCount + i) * 3;
        const ob = (g * b.jointCount + j) * 3;
        const d = Math.hypot(
          a.positions[oa] - b.positions[ob],
          a.positions[oa + 1] - b.positions[ob + 1],
          a.positions[oa + 2] - b.positions[ob + 2],
        );
        if (!Number.isNaN(d)) {
          sum += d;
          n++;
        }
      }
      if (n) out[f] = sum / n;
    }
    return out;
  }

  global.VideomocapMotion = {
    FormatError,
    parseASF,
    parseAMC,
    parseBVH,
    fromAcclaim,
    fromBVH,
    fromJointsJSON,
    fromSource,
    frameAtTime,
    mpjpe,
    sharedJoints,
    METRIC_JOINTS,
  };
})(typeof window !== "undefined" ? window : globalThis);
