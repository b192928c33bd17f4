// stitch4d viewer: the page. It keeps the view (eye position, yaw, pitch, field of view,
// projection, scene time) and sends it to the viewer node over a WebSocket; the node asks
// the reconstruction node for renders and sends back JPEGs (small while the view moves,
// full size once it rests), the rig's cameras and bridges, the node's status and the
// Gaussians' centres. No build step, no library: plain browser JavaScript.
//
// World frame: right-handed, z up, metres (REP-103). Yaw turns about z from +x, pitch
// tilts up from the horizon; the body looks along its x axis.
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const canvas = $("view");
  const ctx = canvas.getContext("2d");
  const top = $("top");
  const topCtx = top.getContext("2d");

  // What the page shows and asks for.
  const state = {
    position: [0, 0, 2],
    yaw: 0,
    pitch: 0,
    fov_deg: 90,
    projection: "pinhole",
    live: true,
    time_s: null,
    playing: false,
    moving: false,
    orbit: 8, // distance to the point the view orbits about (m)
  };
  // What the page has seen, for the status panel and for tests driving the page.
  const seen = {
    connected: false,
    frames: 0,
    frameTimes: [],
    lastFrame: null,
    lastSnapshot: null,
    status: null,
    statusAt: 0,
    rig: null,
    cloud: null,
    errors: [],
    sentViews: 0,
  };
  // For tests and the console: the page's state, and raw text to the node.
  window.stitch4dViewer = {
    state,
    seen,
    sendView: () => sendView(state.moving),
    sendRaw: (text) => ws && ws.readyState === WebSocket.OPEN && (ws.send(text), true),
  };

  let ws = null;
  let lastSend = 0;
  let pendingSend = null;
  let lastInteract = 0;
  let placed = false;

  function forward(yaw, pitch) {
    return [Math.cos(pitch) * Math.cos(yaw), Math.cos(pitch) * Math.sin(yaw), Math.sin(pitch)];
  }

  function say(text) {
    seen.errors.push(text);
    if (seen.errors.length > 50) seen.errors.shift();
    const li = document.createElement("li");
    li.textContent = new Date().toLocaleTimeString() + " " + text;
    const ul = $("messages");
    ul.prepend(li);
    while (ul.children.length > 12) ul.removeChild(ul.lastChild);
  }

  function setConn(text, cls) {
    const c = $("conn");
    c.textContent = text;
    c.className = cls;
  }

  // ---- the WebSocket ----
  function connect() {
    const url = (location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws";
    ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onopen = () => {
      seen.connected = true;
      setConn("connected", "good");
      if (placed) sendView(false);
    };
    ws.onclose = () => {
      seen.connected = false;
      setConn("viewer disconnected: retrying", "bad");
      setTimeout(connect, 2000);
    };
    ws.onerror = () => {}; // onclose follows and says so
    ws.onmessage = (ev) => {
      if (typeof ev.data === "string") onText(ev.data);
      else onBinary(ev.data);
    };
  }

  function send(obj) {
    if (ws && ws.readyState === WebSocket.OPEN) {
      ws.send(JSON.stringify(obj));
      return true;
    }
    return false;
  }

  // Sends the view now, or soon: at most 30 messages a second (the node allows 60).
  function sendView(moving) {
    state.moving = moving;
    const now = performance.now();
    const gap = 1000 / 30;
    if (now - lastSend < gap) {
      if (!pendingSend) {
        pendingSend = setTimeout(() => {
          pendingSend = null;
          sendView(state.moving);
        }, gap - (now - lastSend));
      }
      return;
    }
    lastSend = now;
    const msg = {
      type: "view",
      position: state.position.map((v) => +v.toFixed(4)),
      yaw: state.yaw,
      pitch: state.pitch,
      fov_deg: state.fov_deg,
      projection: state.projection,
      time_s: state.live ? null : state.time_s,
      moving: moving,
    };
    if (send(msg)) seen.sentViews += 1;
  }

  // The user touched the view: drafts until it rests (no input for REST_MS).
  const REST_MS = 120;
  function interacted() {
    lastInteract = performance.now();
    placed = true;
    sendView(true);
  }

  setInterval(() => {
    if (state.moving && !state.playing && performance.now() - lastInteract > REST_MS) {
      sendView(false);
    }
  }, 50);

  // ---- messages from the node ----
  function onText(text) {
    let m;
    try {
      m = JSON.parse(text);
    } catch (e) {
      say("unreadable message from the viewer node");
      return;
    }
    if (m.type === "status") onStatus(m);
    else if (m.type === "rig") onRig(m);
    else if (m.type === "error") say(m.message);
  }

  function onBinary(buf) {
    const bytes = new Uint8Array(buf);
    if (bytes.length < 5) return;
    const kind = bytes[0];
    const hl = new DataView(buf).getUint32(1, true);
    let header;
    try {
      header = JSON.parse(new TextDecoder().decode(bytes.subarray(5, 5 + hl)));
    } catch (e) {
      say("unreadable binary header");
      return;
    }
    const payload = buf.slice(5 + hl);
    if (kind === 1) showFrame(header, payload);
    else if (kind === 2) saveSnapshot(header, payload);
    else if (kind === 3) onCloud(header, payload);
  }

  function showFrame(header, payload) {
    const blob = new Blob([payload], { type: "image/jpeg" });
    createImageBitmap(blob).then(
      (bmp) => {
        ctx.drawImage(bmp, 0, 0, canvas.width, canvas.height);
        bmp.close();
        const now = performance.now();
        seen.frames += 1;
        seen.frameTimes.push(now);
        while (seen.frameTimes.length > 0 && now - seen.frameTimes[0] > 2000) seen.frameTimes.shift();
        seen.lastFrame = { header, at: now, bytes: payload.byteLength };
        overlay();
      },
      () => say("a render that does not decode")
    );
  }

  function saveSnapshot(header, payload) {
    const blob = new Blob([payload], { type: "image/png" });
    seen.lastSnapshot = { header, bytes: payload.byteLength };
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    const t = (header.time_s || 0).toFixed(3);
    a.download = "stitch4d_t" + t + "_step" + header.step + ".png";
    document.body.appendChild(a);
    a.click();
    setTimeout(() => {
      URL.revokeObjectURL(a.href);
      a.remove();
    }, 1000);
    say("snapshot saved (" + a.download + ")");
  }

  function onCloud(header, payload) {
    const n = header.points | 0;
    const dv = new DataView(payload);
    const xs = new Float32Array(n), ys = new Float32Array(n), cs = new Array(n);
    for (let k = 0; k < n && (k + 1) * 15 <= payload.byteLength; k++) {
      xs[k] = dv.getFloat32(k * 15, true);
      ys[k] = dv.getFloat32(k * 15 + 4, true);
      cs[k] = "rgb(" + dv.getUint8(k * 15 + 12) + "," + dv.getUint8(k * 15 + 13) + "," + dv.getUint8(k * 15 + 14) + ")";
    }
    seen.cloud = { n, of: header.of, xs, ys, cs };
    drawTop();
  }

  // One button per place (a camera or a bridge view) that jumps the view to it.
  function placeButtons(container, places, idPrefix, what) {
    const box = $(container);
    box.textContent = "";
    places.forEach((c, i) => {
      const b = document.createElement("button");
      b.textContent = c.name;
      b.id = idPrefix + i;
      b.title = "jump to " + what + c.name;
      b.onclick = () => jumpTo(c);
      box.appendChild(b);
    });
  }

  function onRig(m) {
    seen.rig = m;
    placeButtons("cam-buttons", m.cameras, "camera-", "");
    placeButtons("bridge-buttons", m.bridges, "bridge-", "the bridge view ");
    if (!placed && m.cameras.length > 0) {
      jumpTo(m.cameras[0]);
    }
    drawTop();
  }

  function jumpTo(c) {
    state.position = c.position.slice();
    state.yaw = c.yaw;
    state.pitch = c.pitch;
    placed = true;
    drawTop();
    sendView(false);
  }

  function onStatus(m) {
    seen.status = m;
    seen.statusAt = performance.now();
    const slider = $("time");
    if (m.window_end_s > 0) {
      if (state.live) {
        state.time_s = m.window_end_s;
        slider.value = slider.max;
      } else if (state.time_s !== null) {
        slider.value = sliderOf(state.time_s);
      }
    }
    showTime();
    statusTable();
    if (m.step > 0 && placed && seen.frames === 0 && !state.moving) sendView(false);
  }

  // ---- time ----
  function windowOf() {
    const s = seen.status;
    if (!s || !(s.window_end_s > 0)) return null;
    return [s.window_start_s, s.window_end_s];
  }
  function sliderOf(t) {
    const w = windowOf();
    if (!w || w[1] <= w[0]) return 1000;
    return Math.round(((t - w[0]) / (w[1] - w[0])) * 1000);
  }
  function timeOf(v) {
    const w = windowOf();
    if (!w) return null;
    return w[0] + (v / 1000) * (w[1] - w[0]);
  }
  function showTime() {
    const w = windowOf();
    const t = state.live ? (w ? w[1] : null) : state.time_s;
    $("time-value").textContent = t === null ? "—" : (state.live ? "live " : "") + t.toFixed(2) + " s";
  }

  $("time").addEventListener("input", (e) => {
    const t = timeOf(+e.target.value);
    if (t === null) return;
    state.live = false;
    $("live").checked = false;
    state.time_s = t;
    showTime();
    interacted();
  });
  $("time").addEventListener("change", () => sendView(false));
  $("live").addEventListener("change", (e) => {
    state.live = e.target.checked;
    if (state.live) stopPlay();
    showTime();
    sendView(false);
  });

  let playTimer = null;
  let playLast = 0;
  function stopPlay() {
    state.playing = false;
    $("play").textContent = "▶";
    if (playTimer) clearInterval(playTimer);
    playTimer = null;
  }
  function togglePlay() {
    if (state.playing) {
      stopPlay();
      sendView(false);
      return;
    }
    const w = windowOf();
    if (!w) return;
    state.playing = true;
    state.live = false;
    $("live").checked = false;
    if (state.time_s === null || state.time_s >= w[1]) state.time_s = w[0];
    $("play").textContent = "❚❚";
    playLast = performance.now();
    playTimer = setInterval(() => {
      const now = performance.now();
      const ww = windowOf();
      if (!ww) return;
      state.time_s += (now - playLast) / 1000; // real speed
      playLast = now;
      if (state.time_s > ww[1]) state.time_s = ww[0];
      $("time").value = sliderOf(state.time_s);
      showTime();
      sendView(true);
    }, 100);
  }
  $("play").addEventListener("click", togglePlay);

  // ---- view controls ----
  $("projection").addEventListener("change", (e) => {
    state.projection = e.target.value;
    sendView(false);
  });
  $("fov").addEventListener("input", (e) => {
    state.fov_deg = +e.target.value;
    $("fov-value").textContent = state.fov_deg + "°";
    interacted();
  });
  $("snapshot").addEventListener("click", () => {
    if (send({ type: "snapshot" })) say("snapshot asked for");
  });

  let drag = null;
  canvas.addEventListener("contextmenu", (e) => e.preventDefault());
  canvas.addEventListener("pointerdown", (e) => {
    canvas.setPointerCapture(e.pointerId);
    canvas.focus();
    drag = { x: e.clientX, y: e.clientY, pan: e.shiftKey || e.button === 2 };
  });
  canvas.addEventListener("pointerup", () => {
    // the end of a drag is the view at rest: the full size at once, not after REST_MS
    if (drag && state.moving && !state.playing) sendView(false);
    drag = null;
  });
  canvas.addEventListener("pointercancel", () => {
    drag = null;
  });
  canvas.addEventListener("pointermove", (e) => {
    if (!drag) return;
    const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
    drag.x = e.clientX;
    drag.y = e.clientY;
    if (drag.pan) pan(dx, dy);
    else orbit(dx, dy);
    interacted();
  });
  canvas.addEventListener(
    "wheel",
    (e) => {
      e.preventDefault();
      const f = forward(state.yaw, state.pitch);
      const pivot = state.position.map((p, i) => p + f[i] * state.orbit);
      state.orbit = Math.min(500, Math.max(0.5, state.orbit * Math.exp(e.deltaY * 0.001)));
      state.position = pivot.map((p, i) => p - f[i] * state.orbit);
      interacted();
    },
    { passive: false }
  );

  // Drag: the eye orbits the point `orbit` metres ahead.
  function orbit(dx, dy) {
    const f = forward(state.yaw, state.pitch);
    const pivot = state.position.map((p, i) => p + f[i] * state.orbit);
    state.yaw -= dx * 0.005;
    state.pitch = Math.max(-1.5, Math.min(1.5, state.pitch + dy * 0.005));
    const g = forward(state.yaw, state.pitch);
    state.position = pivot.map((p, i) => p - g[i] * state.orbit);
  }
  function pan(dx, dy) {
    const s = state.orbit * 0.002;
    const left = [-Math.sin(state.yaw), Math.cos(state.yaw), 0];
    state.position = state.position.map((p, i) => p + left[i] * dx * s + (i === 2 ? dy * s : 0));
  }

  const keys = new Set();
  window.addEventListener("keydown", (e) => {
    if (e.target && (e.target.tagName === "INPUT" || e.target.tagName === "SELECT")) return;
    if (e.key === " ") {
      e.preventDefault();
      togglePlay();
      return;
    }
    if (e.key === "+" || e.key === "=") {
      state.fov_deg = Math.max(10, state.fov_deg - 5);
    } else if (e.key === "-") {
      state.fov_deg = Math.min(150, state.fov_deg + 5);
    } else {
      keys.add(e.key.toLowerCase());
      return;
    }
    $("fov").value = state.fov_deg;
    $("fov-value").textContent = state.fov_deg + "°";
    interacted();
  });
  window.addEventListener("keyup", (e) => keys.delete(e.key.toLowerCase()));
  window.addEventListener("blur", () => keys.clear());

  let lastTick = performance.now();
  function tick(now) {
    const dt = Math.min(0.1, (now - lastTick) / 1000);
    lastTick = now;
    if (keys.size > 0) {
      const speed = 4 * dt; // m per frame at 4 m/s
      const f = [Math.cos(state.yaw), Math.sin(state.yaw), 0];
      const l = [-Math.sin(state.yaw), Math.cos(state.yaw), 0];
      let moved = false;
      const add = (v, s) => {
        state.position = state.position.map((p, i) => p + v[i] * s);
        moved = true;
      };
      if (keys.has("w")) add(f, speed);
      if (keys.has("s")) add(f, -speed);
      if (keys.has("a")) add(l, speed);
      if (keys.has("d")) add(l, -speed);
      if (keys.has("e")) add([0, 0, 1], speed);
      if (keys.has("q")) add([0, 0, 1], -speed);
      if (keys.has("arrowleft")) { state.yaw += 1.5 * dt; moved = true; }
      if (keys.has("arrowright")) { state.yaw -= 1.5 * dt; moved = true; }
      if (keys.has("arrowup")) { state.pitch = Math.min(1.5, state.pitch + dt); moved = true; }
      if (keys.has("arrowdown")) { state.pitch = Math.max(-1.5, state.pitch - dt); moved = true; }
      if (moved) interacted();
    }
    drawTop();
    requestAnimationFrame(tick);
  }
  requestAnimationFrame(tick);

  // The suite's health, from the age of its last status (a timer, not the animation
  // frame: it goes on in a background tab).
  setInterval(() => {
    if (!seen.connected) return;
    if (performance.now() - seen.statusAt > 3500) {
      setConn(seen.status ? "suite not responding: showing the last render" : "waiting for the reconstruction node", "warn");
    } else {
      setConn("connected", "good");
    }
  }, 500);

  // ---- panels ----
  function fps() {
    const t = seen.frameTimes;
    if (t.length < 2) return 0;
    return ((t.length - 1) * 1000) / (t[t.length - 1] - t[0]);
  }

  function overlay() {
    const f = seen.lastFrame;
    if (!f) return;
    const h = f.header;
    $("overlay").textContent =
      h.quality + " · step " + h.step + " · t " + (+h.time_s).toFixed(2) + " s · render " +
      (+h.latency_ms).toFixed(0) + " ms · " + fps().toFixed(1) + " frames/s";
  }

  function statusTable() {
    const s = seen.status;
    if (!s) return;
    const ms = (v) => (v > 0 ? v.toFixed(0) + " ms" : "—");
    const rows = [
      ["frames trained", s.frames_trained + " of " + s.frames_received],
      ["capture → model", ms(s.model_p50_ms) + " / " + ms(s.model_p99_ms)],
      ["steps/s", s.steps_per_s.toFixed(1)],
      ["step", s.step],
      ["Gaussians", s.gaussians],
      ["capture → first render", ms(s.render_p50_ms) + " / " + ms(s.render_p99_ms)],
      ["last render on the node", seen.lastFrame ? ms(+seen.lastFrame.header.latency_ms) : "—"],
      ["renders ok / refused", s.renders_ok + " / " + s.renders_failed],
      ["frames/s on this page", fps().toFixed(1)],
      ["messages refused", seen.errors.length],
      ["live PSNR traj. / seen", s.live_psnr ? s.live_psnr.trajectory_db.toFixed(2) + " / " + s.live_psnr.seen_db.toFixed(2) + " dB at " + s.live_psnr.at_s.toFixed(0) + " s" : "not scored"],
      ["pages open", s.pages],
    ];
    const body = $("status").tBodies[0];
    body.textContent = "";
    for (const [k, v] of rows) {
      const tr = document.createElement("tr");
      const a = document.createElement("td");
      const b = document.createElement("td");
      a.textContent = k;
      b.textContent = v;
      tr.append(a, b);
      body.appendChild(tr);
    }
  }

  // The camera network from above: Gaussians' centres, cameras and bridges with their
  // headings, and the view's eye.
  function drawTop() {
    const W = top.width, H = top.height;
    topCtx.fillStyle = "#0d0f12";
    topCtx.fillRect(0, 0, W, H);
    const rig = seen.rig;
    const pts = [];
    if (rig) {
      for (const c of rig.cameras) pts.push(c.position);
      for (const b of rig.bridges) pts.push(b.position);
    }
    pts.push(state.position);
    let minx = Infinity, maxx = -Infinity, miny = Infinity, maxy = -Infinity;
    for (const p of pts) {
      minx = Math.min(minx, p[0]); maxx = Math.max(maxx, p[0]);
      miny = Math.min(miny, p[1]); maxy = Math.max(maxy, p[1]);
    }
    const span = Math.max(maxx - minx, maxy - miny, 10) * 1.6;
    const cx = (minx + maxx) / 2, cy = (miny + maxy) / 2;
    const sx = (x) => W / 2 + ((x - cx) / span) * W;
    const sy = (y) => H / 2 - ((y - cy) / span) * H; // +y up on screen
    const c = seen.cloud;
    if (c) {
      for (let k = 0; k < c.n; k++) {
        topCtx.fillStyle = c.cs[k];
        topCtx.fillRect(sx(c.xs[k]), sy(c.ys[k]), 1.5, 1.5);
      }
    }
    const arrow = (p, yaw, color, size) => {
      const x = sx(p[0]), y = sy(p[1]);
      topCtx.fillStyle = color;
      topCtx.beginPath();
      topCtx.moveTo(x + Math.cos(yaw) * size * 1.8, y - Math.sin(yaw) * size * 1.8);
      topCtx.lineTo(x + Math.cos(yaw + 2.5) * size, y - Math.sin(yaw + 2.5) * size);
      topCtx.lineTo(x + Math.cos(yaw - 2.5) * size, y - Math.sin(yaw - 2.5) * size);
      topCtx.closePath();
      topCtx.fill();
    };
    if (rig) {
      topCtx.font = "11px sans-serif";
      for (const b of rig.bridges) arrow(b.position, b.yaw, "#4aa3ff", 4);
      for (const cam of rig.cameras) {
        arrow(cam.position, cam.yaw, "#ffd24a", 7);
        topCtx.fillStyle = "#ffd24a";
        topCtx.fillText(cam.name, sx(cam.position[0]) + 8, sy(cam.position[1]) - 8);
      }
    }
    arrow(state.position, state.yaw, "#ff4a4a", 6);
  }

  setInterval(statusTable, 1000);
  connect();
})();
