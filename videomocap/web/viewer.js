// videomocap viewer: the page. Draws the motions of web/motion.js with three.js (global THREE,
// vendored in three.min.js), plays them with a timeline, a video and a second motion to
// compare, and loads files dropped on it. Exposes window.viewer for scripts and tests:
//   await viewer.ready; viewer.jointsAt(N) -> {joint name: [x, y, z] metres | null}
//   viewer.setFrame(N), play(), pause(), mpjpe(N) (metres), setView("front"|"side"|"top")
(function () {
  "use strict";
  const M = window.VideomocapMotion;
  const $ = (id) => document.getElementById(id);
  const COLORS = { main: 0x2563eb, compare: 0xea580c };
  const TRAIL_SECONDS = 0.75;

  const state = {
    main: null,
    compare: null,
    views: [],
    frame: 0,
    playing: false,
    speed: 1,
    clockStart: 0,
    timeStart: 0,
    mpjpe: null,
    video: null,
    center: new THREE.Vector3(),
    extent: 2,
    asf: null, // the last ASF {name, text}, so that an AMC dropped alone can use it
    dirty: true,
    rendered: 0,
    errors: [],
  };

  // ---- the scene -----------------------------------------------------------------------
  const canvas = $("scene");
  const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  renderer.shadowMap.enabled = true;
  renderer.shadowMap.type = THREE.PCFShadowMap;
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0xf4f5f7);
  scene.fog = new THREE.Fog(0xf4f5f7, 12, 28); // fades the grid before the horizon
  const camera = new THREE.PerspectiveCamera(40, 1, 0.02, 500);
  const controls = new THREE.OrbitControls(camera, canvas);
  controls.addEventListener("change", () => (state.dirty = true));
  scene.add(new THREE.HemisphereLight(0xffffff, 0x9ca3af, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 2.0);
  sun.castShadow = true;
  sun.shadow.mapSize.set(2048, 2048);
  sun.shadow.bias = -0.0005;
  scene.add(sun, sun.target);
  const floor = new THREE.Group();
  const grid = floorGrid(30, 0.5);
  const shadowPlane = new THREE.Mesh(new THREE.PlaneGeometry(80, 80), new THREE.ShadowMaterial({ opacity: 0.28 }));
  shadowPlane.rotation.x = -Math.PI / 2;
  shadowPlane.receiveShadow = true;
  grid.position.y = 0.001;
  floor.add(shadowPlane, grid);
  scene.add(floor);

  // A floor grid of short segments: a line that crosses the camera's near plane is dropped
  // whole by some WebGL implementations (SwiftShader, i.e. headless Chromium), so no line is
  // longer than one cell.
  function floorGrid(size, step) {
    const half = size / 2;
    const n = Math.round(size / step);
    const points = [];
    const colours = [];
    for (let i = 0; i <= n; i++) {
      const k = -half + i * step;
      const shade = Math.abs(k) < 1e-9 ? 0.55 : Math.abs(k % 1) < 1e-9 ? 0.72 : 0.84;
      for (let j = 0; j < n; j++) {
        const a = -half + j * step;
        points.push(a, 0, k, a + step, 0, k, k, 0, a, k, 0, a + step);
        for (let c = 0; c < 4; c++) colours.push(shade, shade, shade + 0.02);
      }
    }
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute("position", new THREE.BufferAttribute(new Float32Array(points), 3));
    geometry.setAttribute("color", new THREE.BufferAttribute(new Float32Array(colours), 3));
    return new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true }));
  }

  function resize() {
    const w = canvas.clientWidth || window.innerWidth;
    const h = canvas.clientHeight || window.innerHeight;
    renderer.setSize(w, h, false);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    drawPlot();
    state.dirty = true;
  }
  window.addEventListener("resize", resize);

  // ---- one motion drawn ----------------------------------------------------------------
  const UP = new THREE.Vector3(0, 1, 0);
  class SkeletonView {
    constructor(motion, color) {
      this.motion = motion;
      this.group = new THREE.Group();
      this.material = new THREE.MeshStandardMaterial({ color, roughness: 0.45, metalness: 0.05 });
      this.jointGeometry = new THREE.SphereGeometry(0.024, 16, 12);
      this.boneGeometry = new THREE.CylinderGeometry(0.015, 0.015, 1, 12);
      this.boneGeometry.translate(0, 0.5, 0);
      // A joint no bone reaches (e.g. an unlabelled keypoint) is not drawn, unless none is.
      const used = new Set(motion.edges.flat());
      this.drawn = motion.names.map((_, j) => used.has(j) || motion.edges.length === 0);
      this.joints = motion.names.map(() => {
        const mesh = new THREE.Mesh(this.jointGeometry, this.material);
        mesh.castShadow = true;
        this.group.add(mesh);
        return mesh;
      });
      this.bones = motion.edges.map(() => {
        const mesh = new THREE.Mesh(this.boneGeometry, this.material);
        mesh.castShadow = true;
        this.group.add(mesh);
        return mesh;
      });
      // Trails follow the extremities: the joints that end a chain (hands, feet, head).
      const parents = new Set(motion.edges.map(([a]) => a));
      const leaves = motion.edges.map(([, b]) => b).filter((b) => !parents.has(b));
      this.trailLength = Math.max(2, Math.round(TRAIL_SECONDS * motion.fps));
      this.lineMaterial = new THREE.LineBasicMaterial({ color, transparent: true, opacity: 0.55 });
      this.trails = leaves.map((j) => {
        const geometry = new THREE.BufferGeometry();
        const buffer = new THREE.BufferAttribute(new Float32Array(this.trailLength * 3), 3);
        buffer.setUsage(THREE.DynamicDrawUsage);
        geometry.setAttribute("position", buffer);
        const line = new THREE.Line(geometry, this.lineMaterial);
        line.frustumCulled = false;
        this.group.add(line);
        return { joint: j, line, buffer };
      });
      scene.add(this.group);
    }

    point(f, j) {
      const o = (f * this.motion.jointCount + j) * 3;
      const p = this.motion.positions;
      return [p[o], p[o + 1], p[o + 2]];
    }

    update(f, showTrails) {
      this.group.visible = f >= 0;
      if (f < 0) return;
      const points = this.motion.names.map((_, j) => this.point(f, j));
      const ok = points.map((q) => !q.some(Number.isNaN));
      this.joints.forEach((mesh, j) => {
        if (ok[j]) mesh.position.set(...points[j]);
        mesh.visible = ok[j] && this.drawn[j];
      });
      this.motion.edges.forEach(([a, b], k) => {
        const mesh = this.bones[k];
        mesh.visible = ok[a] && ok[b];
        if (!mesh.visible) return;
        const from = new THREE.Vector3(...points[a]);
        const along = new THREE.Vector3(...points[b]).sub(from);
        const length = along.length();
        mesh.visible = length > 1e-6;
        if (!mesh.visible) return;
        mesh.position.copy(from);
        mesh.quaternion.setFromUnitVectors(UP, along.divideScalar(length));
        mesh.scale.set(1, length, 1);
      });
      for (const trail of this.trails) {
        trail.line.visible = showTrails;
        if (!showTrails) continue;
        let n = 0;
        const array = trail.buffer.array;
        for (let g = Math.max(0, f - this.trailLength + 1); g <= f; g++) {
          const q = this.point(g, trail.joint);
          if (q.some(Number.isNaN)) continue;
          array.set(q, 3 * n++);
        }
        trail.line.geometry.setDrawRange(0, n);
        trail.buffer.needsUpdate = true;
      }
    }

    dispose() {
      scene.remove(this.group);
      this.jointGeometry.dispose();
      this.boneGeometry.dispose();
      this.material.dispose();
      this.lineMaterial.dispose();
      this.trails.forEach((t) => t.line.geometry.dispose());
    }
  }

  // ---- framing, floor, views -----------------------------------------------------------
  function bounds(motions) {
    const lo = [Infinity, Infinity, Infinity];
    const hi = [-Infinity, -Infinity, -Infinity];
    for (const m of motions) {
      const p = m.positions;
      for (let o = 0; o < p.length; o += 3) {
        for (let i = 0; i < 3; i++) {
          const v = p[o + i];
          if (v < lo[i]) lo[i] = v;
          if (v > hi[i]) hi[i] = v;
        }
      }
    }
    return lo[0] === Infinity ? [[-1, 0, -1], [1, 2, 1]] : [lo, hi];
  }

  // The floor at the lowest point of the motions; the camera on the whole path, or (Follow)
  // on the performer, who then stays in view however far the clip travels.
  function frameScene() {
    const motions = [state.main, state.compare].filter(Boolean);
    const [lo, hi] = bounds(motions);
    floor.position.set((lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2);
    const height = Math.min(Math.max(hi[1] - lo[1], 1), 2.5);
    const path = Math.max(hi[0] - lo[0], hi[2] - lo[2]);
    const root = state.main ? [0, 1, 2].map((i) => state.main.positions[i]) : [0, 0, 0];
    const follow = $("follow").checked && !root.some(Number.isNaN);
    state.center.set(
      follow ? root[0] : (lo[0] + hi[0]) / 2,
      lo[1] + height / 2,
      follow ? root[2] : (lo[2] + hi[2]) / 2,
    );
    state.extent = follow ? Math.max(height, 1.5) : Math.max(path, height, 1.5);
    const r = Math.max(path, height) / 2 + 1.5;
    const middle = new THREE.Vector3((lo[0] + hi[0]) / 2, lo[1], (lo[2] + hi[2]) / 2);
    Object.assign(sun.shadow.camera, { left: -r, right: r, top: r, bottom: -r, near: 0.1, far: 40 });
    sun.shadow.camera.updateProjectionMatrix();
    sun.position.copy(middle).add(new THREE.Vector3(2, 8, 4));
    sun.target.position.copy(middle);
    sun.target.updateMatrixWorld();
    setView("front");
  }

  function setView(name) {
    const d = 1.4 * state.extent + 1.8;
    let c = state.center;
    const offsets = {
      front: [0, 0.35 * d, d],
      side: [d, 0.35 * d, 0],
      top: [0, d * 1.2, 1e-3],
    };
    if (!offsets[name]) throw new RangeError(`unknown view "${name}" (front, side, top)`);
    if ($("follow").checked && state.views.length) {
      const root = state.views[0].point(state.frame, 0);
      if (!root.some(Number.isNaN)) c = new THREE.Vector3(root[0], state.center.y, root[2]);
    }
    controls.target.copy(c);
    camera.position.set(c.x + offsets[name][0], c.y + offsets[name][1], c.z + offsets[name][2]);
    camera.lookAt(c);
    controls.update();
    state.dirty = true;
  }

  // ---- the timeline --------------------------------------------------------------------
  const scrub = $("scrub");
  const plot = $("plot");

  function drawPlot() {
    const w = plot.clientWidth;
    const h = plot.clientHeight;
    plot.width = w * (window.devicePixelRatio || 1);
    plot.height = h * (window.devicePixelRatio || 1);
    const g = plot.getContext("2d");
    g.setTransform(plot.width / Math.max(w, 1), 0, 0, plot.height / Math.max(h, 1), 0, 0);
    g.clearRect(0, 0, w, h);
    const e = state.mpjpe;
    if (!e || !state.main) return;
    let top = 0;
    for (const v of e) if (v > top) top = v;
    if (!(top > 0)) return;
    const T = e.length;
    g.fillStyle = "rgba(234, 88, 12, 0.25)";
    g.strokeStyle = "#c2410c";
    g.lineWidth = 1;
    const x = (f) => (T > 1 ? (f / (T - 1)) * w : 0);
    const y = (f) => h - 2 - (e[f] / top) * (h - 14);
    // Runs of frames where both motions exist: filled under the curve, then outlined.
    for (let f = 0; f < T; ) {
      if (Number.isNaN(e[f])) {
        f++;
        continue;
      }
      const start = f;
      g.beginPath();
      g.moveTo(x(start), h);
      for (; f < T && !Number.isNaN(e[f]); f++) g.lineTo(x(f), y(f));
      g.lineTo(x(f - 1), h);
      g.closePath();
      g.fill();
      g.beginPath();
      for (let k = start; k < f; k++) (k === start ? g.moveTo : g.lineTo).call(g, x(k), y(k));
      g.stroke();
    }
    g.fillStyle = "#6b7280";
    g.font = "10px system-ui, sans-serif";
    g.fillText(`MPJPE max ${(top * 1000).toFixed(0)} mm`, 4, 11);
  }

  function showFrame(f) {
    const m = state.main;
    if (!m) return;
    f = Math.max(0, Math.min(m.frameCount - 1, Math.round(f)));
    state.frame = f;
    const trails = $("trails").checked;
    const t = m.timestamps[f];
    state.views[0].update(f, trails);
    if (state.compare) state.views[1].update(M.frameAtTime(state.compare, t), trails);
    if ($("follow").checked) {
      const root = state.views[0].point(f, 0);
      if (!root.some(Number.isNaN)) {
        const shift = new THREE.Vector3(root[0], controls.target.y, root[2]).sub(controls.target);
        controls.target.add(shift);
        camera.position.add(shift);
        controls.update();
      }
    }
    scrub.value = String(f);
    $("frame-label").textContent = `frame ${f} / ${m.frameCount - 1} · ${(t - m.timestamps[0]).toFixed(3)} s`;
    if (state.mpjpe) {
      const e = state.mpjpe[f];
      $("mpjpe-label").textContent = Number.isNaN(e) ? "MPJPE –" : `MPJPE ${(e * 1000).toFixed(1)} mm`;
    }
    state.dirty = true;
  }

  // ---- playback and the video ----------------------------------------------------------
  const video = $("video");

  function videoActive() {
    return Boolean(state.video) && video.readyState >= 1 && !video.error;
  }

  function motionTime(f) {
    return state.main.timestamps[f] - state.main.timestamps[0];
  }

  function syncVideo() {
    if (!videoActive()) return;
    const t = motionTime(state.frame);
    if (Math.abs(video.currentTime - t) > 0.5 / state.main.fps) video.currentTime = t;
  }

  function play() {
    if (!state.main || state.playing) return;
    if (state.frame >= state.main.frameCount - 1) showFrame(0);
    state.playing = true;
    state.clockStart = performance.now();
    state.timeStart = motionTime(state.frame);
    if (videoActive()) {
      syncVideo();
      video.playbackRate = state.speed;
      video.play().catch(() => {});
    }
    $("play").textContent = "Pause";
  }

  function pause() {
    state.playing = false;
    if (state.video) video.pause();
    $("play").textContent = "Play";
    syncVideo();
  }

  function setFrame(f) {
    if (state.playing) pause();
    showFrame(f);
    syncVideo();
  }

  function setSpeed(speed) {
    const s = Number(speed);
    if (!(s > 0)) throw new RangeError(`speed must be > 0, got ${speed}`);
    if (state.playing) {
      state.timeStart = motionTime(state.frame);
      state.clockStart = performance.now();
    }
    state.speed = s;
    video.playbackRate = s;
    $("speed").value = String(s);
  }

  function tick(now) {
    const m = state.main;
    if (state.playing && m) {
      const duration = motionTime(m.frameCount - 1) + 1 / m.fps;
      let t;
      // The video leads while it plays; past its end (a shorter video) the clock goes on.
      if (videoActive() && !video.paused && !video.ended) {
        t = video.currentTime;
        state.timeStart = t;
        state.clockStart = now;
      } else t = state.timeStart + ((now - state.clockStart) / 1000) * state.speed;
      if (t >= duration) {
        t = 0; // loop
        state.timeStart = 0;
        state.clockStart = now;
        if (videoActive()) {
          video.currentTime = 0;
          video.play().catch(() => {});
        }
      }
      const f = M.frameAtTime(m, t + m.timestamps[0]);
      if (f !== state.frame && f >= 0) showFrame(f);
    }
    if (state.dirty) {
      renderer.render(scene, camera);
      state.dirty = false;
      state.rendered++;
    }
    requestAnimationFrame(tick);
  }

  // ---- loading motions -----------------------------------------------------------------
  function showError(error) {
    const message = error && error.message ? error.message : String(error);
    state.errors.push(message);
    const box = $("error");
    box.textContent = message;
    box.hidden = false;
  }

  function legend() {
    const items = [[state.main, COLORS.main], [state.compare, COLORS.compare]].filter(([m]) => m);
    $("legend").innerHTML = "";
    for (const [m, color] of items) {
      const swatch = document.createElement("span");
      swatch.className = "swatch";
      swatch.style.background = "#" + color.toString(16).padStart(6, "0");
      const name = document.createElement("span");
      name.textContent = m.name;
      const note = document.createElement("span");
      note.className = "note";
      note.textContent = `${m.note} · ${m.frameCount} frames`;
      $("legend").append(swatch, name, note);
    }
  }

  function setMotions(main, compare, videoUrl) {
    pause();
    state.views.forEach((v) => v.dispose());
    state.main = main;
    state.compare = compare || null;
    state.views = [new SkeletonView(main, COLORS.main)];
    if (state.compare) state.views.push(new SkeletonView(state.compare, COLORS.compare));
    state.mpjpe = state.compare ? M.mpjpe(main, state.compare) : null;
    $("mpjpe-label").textContent = "";
    state.video = videoUrl || null;
    if (state.video) {
      video.src = state.video;
      video.hidden = false;
    } else {
      video.removeAttribute("src");
      video.hidden = true;
      video.load();
    }
    scrub.max = String(main.frameCount - 1);
    document.body.classList.remove("empty");
    $("error").hidden = true;
    legend();
    frameScene();
    drawPlot();
    showFrame(0);
  }

  async function readDropped(file) {
    let name = file.name;
    let text;
    if (/\.gz$/i.test(name)) {
      const stream = file.stream().pipeThrough(new DecompressionStream("gzip"));
      text = await new Response(stream).text();
      name = name.slice(0, -3);
    } else {
      text = await file.text();
    }
    return { name, text };
  }

  // An AMC's rate, as skeleton.load_amc finds it: the comment videomocap writes
  // ("# frame rate: 30 fps", skeleton.rate_comment), else CMU's rate for the clip name (60 fps
  // for subjects 60 and 61, else 120; skeleton.default_fps).
  function amcFps(name, text) {
    for (const line of text.split(/\r?\n/)) {
      const trimmed = line.trim();
      if (!trimmed.startsWith("#")) continue;
      const stated = /^#\s*frame rate:?\s*([0-9]+(?:\.[0-9]*)?)\s*fps\b/i.exec(trimmed);
      if (stated && Number(stated[1]) > 0) return Number(stated[1]);
    }
    const match = /^(\d+)_\d+\.amc/i.exec(name);
    return match && (match[1] === "60" || match[1] === "61") ? 60 : 120;
  }

  // Load dropped (or given) File objects: an ASF + AMC, an AMC (on the last ASF), a BVH, a JSON.
  async function loadFiles(files) {
    const texts = await Promise.all(Array.from(files).map(readDropped));
    const find = (ext) => texts.find((f) => f.name.toLowerCase().endsWith(ext));
    const asf = find(".asf");
    const amc = find(".amc");
    const bvh = find(".bvh");
    const json = find(".json");
    let motion;
    if (amc) {
      const skeleton = asf || state.asf;
      if (!skeleton) throw new M.FormatError(amc.name, null, "drop its ASF with it");
      motion = M.fromAcclaim(skeleton.text, amc.text, {
        fps: amcFps(amc.name, amc.text),
        name: amc.name,
        asfName: skeleton.name,
        amcName: amc.name,
      });
      state.asf = skeleton;
    } else if (bvh) motion = M.fromBVH(bvh.text, { name: bvh.name });
    else if (json) motion = M.fromJointsJSON(json.text, { name: json.name });
    else if (asf) {
      state.asf = asf;
      throw new M.FormatError(asf.name, null, "an ASF alone has no motion: drop an AMC with it");
    } else throw new M.FormatError(texts.map((f) => f.name).join(", "), null, "expected .asf + .amc, .bvh or .json");
    setMotions(motion, null, null);
    return { name: motion.name, frameCount: motion.frameCount };
  }

  async function loadInitial() {
    const inline = document.getElementById("videomocap-data");
    let data;
    if (inline) data = JSON.parse(inline.textContent);
    else if (window.VIDEOMOCAP_SOURCE) {
      const response = await fetch(window.VIDEOMOCAP_SOURCE);
      if (!response.ok) throw new Error(`${window.VIDEOMOCAP_SOURCE}: HTTP ${response.status}`);
      data = await response.json();
    }
    if (!data || !data.main) {
      document.body.classList.add("empty");
      return;
    }
    if (data.main.kind === "acclaim") state.asf = { name: data.main.asf_name, text: data.main.asf };
    const main = M.fromSource(data.main);
    const compare = data.compare ? M.fromSource(data.compare) : null;
    setMotions(main, compare, data.video);
  }

  // ---- the controls --------------------------------------------------------------------
  $("play").addEventListener("click", () => (state.playing ? pause() : play()));
  $("speed").addEventListener("change", (e) => setSpeed(e.target.value));
  scrub.addEventListener("input", () => setFrame(Number(scrub.value)));
  $("trails").addEventListener("change", () => showFrame(state.frame));
  $("follow").addEventListener("change", () => (state.main ? (frameScene(), showFrame(state.frame)) : null));
  document.querySelectorAll("[data-view]").forEach((b) => b.addEventListener("click", () => setView(b.dataset.view)));
  window.addEventListener("keydown", (e) => {
    if (e.target && e.target.tagName === "SELECT") return; // its own arrows pick a speed
    if (e.key === " ") {
      e.preventDefault();
      state.playing ? pause() : play();
    } else if ((e.key === "ArrowRight" || e.key === "ArrowLeft") && state.main) {
      e.preventDefault(); // also on the scrubber, whose own step would ignore Shift
      setFrame(state.frame + (e.key === "ArrowRight" ? 1 : -1) * (e.shiftKey ? 10 : 1));
    } else if (e.key === "1" || e.key === "2" || e.key === "3") {
      setView(["front", "side", "top"][Number(e.key) - 1]);
    }
  });
  const dropZone = $("drop");
  window.addEventListener("dragover", (e) => {
    e.preventDefault();
    dropZone.classList.add("active");
  });
  window.addEventListener("dragleave", () => dropZone.classList.remove("active"));
  window.addEventListener("drop", (e) => {
    e.preventDefault();
    dropZone.classList.remove("active");
    viewer.lastDrop = loadFiles(e.dataTransfer.files).catch((error) => {
      showError(error);
      throw error;
    });
    viewer.lastDrop.catch(() => {});
  });
  video.addEventListener("loadedmetadata", () => syncVideo());

  function requireMain() {
    if (!state.main) throw new Error("no motion loaded");
    return state.main;
  }

  function checkFrame(m, n) {
    if (!Number.isInteger(n) || n < 0 || n >= m.frameCount) {
      throw new RangeError(`frame ${n} outside 0..${m.frameCount - 1}`);
    }
    return n;
  }

  const viewer = {
    get frameCount() { return state.main ? state.main.frameCount : 0; },
    get fps() { return state.main ? state.main.fps : null; },
    get name() { return state.main ? state.main.name : null; },
    get kind() { return state.main ? state.main.kind : null; },
    get rendered() { return state.rendered; },
    get errors() { return state.errors.slice(); },
    frame: () => state.frame,
    isPlaying: () => state.playing,
    play,
    pause,
    setFrame: (n) => setFrame(checkFrame(requireMain(), n)),
    setSpeed,
    setView,
    jointNames: () => requireMain().names.slice(),
    jointsAt: (n) => requireMain().jointsAt(checkFrame(state.main, n)),
    compareJointsAt(n) {
      const m = requireMain();
      if (!state.compare) return null;
      const g = M.frameAtTime(state.compare, m.timestamps[checkFrame(m, n)]);
      return g < 0 ? null : state.compare.jointsAt(g);
    },
    mpjpe(n) {
      const m = requireMain();
      if (!state.mpjpe) return null;
      const e = state.mpjpe[checkFrame(m, n)];
      return Number.isNaN(e) ? null : e;
    },
    camera: () => ({ position: camera.position.toArray(), target: controls.target.toArray() }),
    loadFiles,
    lastDrop: null,
  };
  window.viewer = viewer;
  resize();
  requestAnimationFrame(tick);
  viewer.ready = loadInitial().catch((error) => {
    showError(error);
    throw error;
  });
  viewer.ready.catch(() => {});
})();
