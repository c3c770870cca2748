// The report's plots and 3D view, drawn from the JSON block #report-data (clients/report/page.py).
// No library: SVG written as markup (the HTML parser gives it its namespace), a 2D canvas for the
// 3D view with an orthographic projection we rotate ourselves. Sets document.body.dataset.ready
// once everything is drawn (the browser tests wait for it).
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("report-data").textContent);
  const times = data.times;
  const dt = 1 / data.fps;
  const tStart = times[0];
  const tEnd = times[times.length - 1] + dt;

  function niceTicks(lo, hi, count) {
    const rough = (hi - lo || 1) / count;
    const magnitude = Math.pow(10, Math.floor(Math.log10(rough)));
    const norm = rough / magnitude;
    const step = (norm < 1.5 ? 1 : norm < 3 ? 2 : norm < 7 ? 5 : 10) * magnitude;
    const ticks = [];
    for (let v = Math.ceil(lo / step) * step; v <= hi + step * 1e-9; v += step) ticks.push(+v.toFixed(10));
    return ticks;
  }

  function label(v) {
    return String(+v.toPrecision(3));
  }

  // ---- time profiles ------------------------------------------------------------------------
  const W = 960, H = 190, LEFT = 64, RIGHT = 14, TOP = 10, BOTTOM = 34;
  const xOf = (t) => LEFT + ((t - tStart) / (tEnd - tStart)) * (W - LEFT - RIGHT);

  function profileSvg(values, colour, yTitle, bands, levels) {
    const finite = values.filter((v) => v !== null);
    const yMax = Math.max(...finite, ...levels.map((l) => l.value), 1e-6) * 1.08;
    const yOf = (v) => H - BOTTOM - (v / yMax) * (H - TOP - BOTTOM);
    const parts = [];
    for (const band of bands) {
      const x0 = xOf(band.start), x1 = xOf(band.end);
      parts.push(`<rect class="${band.kind}" x="${x0.toFixed(1)}" y="${TOP}" width="${Math.max(x1 - x0, 0.8).toFixed(1)}" height="${H - TOP - BOTTOM}"` +
        ` fill="${band.kind === "idle" ? "#9ca3af" : colour}" fill-opacity="${band.kind === "idle" ? 0.3 : 0.14}"><title>${band.title}</title></rect>`);
      if (band.kind === "movement") {
        parts.push(`<line x1="${x0.toFixed(1)}" x2="${x0.toFixed(1)}" y1="${TOP}" y2="${H - BOTTOM}" stroke="${colour}" stroke-opacity="0.45"/>`);
        if (x1 - x0 > 14) parts.push(`<text class="band-label" x="${((x0 + x1) / 2).toFixed(1)}" y="${TOP + 11}">${band.number}</text>`);
      }
    }
    for (const tick of niceTicks(0, yMax, 4)) {
      const y = yOf(tick).toFixed(1);
      parts.push(`<line class="grid" x1="${LEFT}" x2="${W - RIGHT}" y1="${y}" y2="${y}"/><text class="tick" x="${LEFT - 6}" y="${y}" dy="4" text-anchor="end">${label(tick)}</text>`);
    }
    for (const tick of niceTicks(tStart, tEnd, 10)) {
      const x = xOf(tick).toFixed(1);
      parts.push(`<line class="axis" x1="${x}" x2="${x}" y1="${H - BOTTOM}" y2="${H - BOTTOM + 4}"/><text class="tick" x="${x}" y="${H - BOTTOM + 17}" text-anchor="middle">${label(tick)}</text>`);
    }
    for (const level of levels) {
      const y = yOf(level.value).toFixed(1);
      parts.push(`<line class="level" x1="${LEFT}" x2="${W - RIGHT}" y1="${y}" y2="${y}"><title>${level.title}</title></line>`);
    }
    let run = [];
    const flush = () => {
      if (run.length > 1) parts.push(`<polyline class="series" fill="none" stroke="${colour}" points="${run.join(" ")}"/>`);
      run = [];
    };
    values.forEach((v, k) => (v === null ? flush() : run.push(`${xOf(times[k]).toFixed(1)},${yOf(v).toFixed(1)}`)));
    flush();
    parts.push(`<line class="axis" x1="${LEFT}" x2="${W - RIGHT}" y1="${H - BOTTOM}" y2="${H - BOTTOM}"/><line class="axis" x1="${LEFT}" x2="${LEFT}" y1="${TOP}" y2="${H - BOTTOM}"/>`);
    parts.push(`<text class="axis-title" x="14" y="${(TOP + H - BOTTOM) / 2}" transform="rotate(-90 14 ${(TOP + H - BOTTOM) / 2})" text-anchor="middle">${yTitle}</text>`);
    parts.push(`<text class="axis-title" x="${W - RIGHT}" y="${H - 2}" text-anchor="end">time (s)</text>`);
    parts.push(`<line class="cursor" x1="${LEFT}" x2="${LEFT}" y1="${TOP}" y2="${H - BOTTOM}"/>`);
    return `<svg viewBox="0 0 ${W} ${H}" role="img" aria-label="${yTitle}">${parts.join("")}</svg>`;
  }

  function bandsOf(hand) {
    const bands = hand.idle.map(([start, end]) => ({ kind: "idle", start, end, title: `idle ${label(start)}–${label(end)} s` }));
    hand.movements.forEach(([start, end], k) =>
      bands.push({ kind: "movement", start, end, number: k + 1, title: `movement ${k + 1}: ${label(start)}–${label(end)} s` }));
    return bands;
  }

  for (const plot of document.querySelectorAll(".plot")) {
    const hand = data.hands[+plot.dataset.hand];
    const bands = bandsOf(hand);
    if (plot.dataset.kind === "speed") {
      const levels = [
        { value: data.idleSpeed, title: `idle under ${data.idleSpeed} m/s` },
        { value: data.movementOnSpeed, title: `a movement starts above ${data.movementOnSpeed} m/s` },
      ];
      plot.innerHTML = profileSvg(hand.speed, hand.colour, "wrist speed (m/s)", bands, levels);
    } else {
      plot.innerHTML = profileSvg(hand.aperture, hand.colour, "grip aperture (m)", bands, []);
    }
  }

  function setCursor(t) {
    const x = xOf(t).toFixed(1);
    for (const line of document.querySelectorAll("line.cursor")) {
      line.setAttribute("x1", x);
      line.setAttribute("x2", x);
    }
  }

  // ---- 3D view ------------------------------------------------------------------------------
  const canvas = document.getElementById("view3d");
  const context = canvas.getContext("2d");
  const scrub = document.getElementById("scrub");
  const play = document.getElementById("play");
  const timeLabel = document.getElementById("time-label");
  const view = { yaw: -0.7, pitch: 0.45, zoom: 1, index: 0 };

  const low = [Infinity, Infinity, Infinity], high = [-Infinity, -Infinity, -Infinity];
  for (const hand of data.hands) {
    for (const joints of hand.joints) {
      if (joints === null) continue;
      for (let i = 0; i < joints.length; i++) {
        const v = joints[i];
        if (v === null) continue;
        low[i % 3] = Math.min(low[i % 3], v);
        high[i % 3] = Math.max(high[i % 3], v);
      }
    }
  }
  const centre = low.map((l, a) => (Number.isFinite(l) ? (l + high[a]) / 2 : 0));
  const radius = Math.max(...low.map((l, a) => (Number.isFinite(l) ? (high[a] - l) / 2 : 0)), 0.05) * 1.25;

  function project(x, y, z, width, height) {
    // turn about the vertical (z) axis by yaw, then tilt towards the viewer by pitch
    const px = x - centre[0], py = y - centre[1], pz = z - centre[2];
    const cy = Math.cos(view.yaw), sy = Math.sin(view.yaw), cp = Math.cos(view.pitch), sp = Math.sin(view.pitch);
    const across = cy * px - sy * py, depth = sy * px + cy * py;
    const up = cp * pz + sp * depth;
    const scale = (view.zoom * Math.min(width, height)) / (2.1 * radius);
    return [width / 2 + scale * across, height / 2 - scale * up];
  }

  function point(joints, j) {
    const x = joints[3 * j], y = joints[3 * j + 1], z = joints[3 * j + 2];
    return x === null || y === null || z === null ? null : [x, y, z];
  }

  function drawAxes(width, height) {
    // the world's axes as a small gizmo in the bottom left corner, turned with the view
    const at = [46, height - 46];
    ["x", "y", "z"].forEach((name, a) => {
      const end = centre.slice();
      end[a] += radius * 0.12 / view.zoom;
      const [u0, v0] = project(...centre, width, height), [u1, v1] = project(...end, width, height);
      const tip = [at[0] + u1 - u0, at[1] + v1 - v0];
      context.strokeStyle = "#6b7280";
      context.lineWidth = 1.2;
      context.beginPath();
      context.moveTo(...at);
      context.lineTo(...tip);
      context.stroke();
      context.fillStyle = "#374151";
      context.fillText(name, tip[0] + 3, tip[1] - 3);
    });
  }

  function draw() {
    const ratio = window.devicePixelRatio || 1;
    const width = canvas.clientWidth, height = canvas.clientHeight;
    if (canvas.width !== Math.round(width * ratio)) {
      canvas.width = Math.round(width * ratio);
      canvas.height = Math.round(height * ratio);
    }
    context.setTransform(ratio, 0, 0, ratio, 0, 0);
    context.fillStyle = "#f8fafc";
    context.fillRect(0, 0, width, height);
    context.font = "13px system-ui, sans-serif";
    drawAxes(width, height);
    const k = view.index;
    data.hands.forEach((hand, h) => {
      context.strokeStyle = hand.colour;
      context.globalAlpha = 0.35;
      context.lineWidth = 1.5;
      context.beginPath();
      let drawing = false;
      for (const joints of hand.joints) {
        const wrist = joints === null ? null : point(joints, 0);
        if (wrist === null) {
          drawing = false;
          continue;
        }
        const p = project(...wrist, width, height);
        drawing ? context.lineTo(...p) : context.moveTo(...p);
        drawing = true;
      }
      context.stroke();
      context.globalAlpha = 1;
      const joints = hand.joints[k];
      context.fillStyle = hand.colour;
      context.fillText(`${hand.name}${joints === null ? " (not seen)" : ""}`, 12, 40 + 18 * h);
      if (joints === null) return;
      context.lineWidth = 3;
      for (const [a, b] of data.bones) {
        const pa = point(joints, a), pb = point(joints, b);
        if (pa === null || pb === null) continue;
        context.beginPath();
        context.moveTo(...project(...pa, width, height));
        context.lineTo(...project(...pb, width, height));
        context.stroke();
      }
      for (let j = 0; j < 21; j++) {
        const p = point(joints, j);
        if (p === null) continue;
        const [u, v] = project(...p, width, height);
        context.beginPath();
        context.arc(u, v, j === 0 ? 5 : 2.5, 0, 2 * Math.PI);
        context.fill();
      }
    });
    context.fillStyle = "#111827";
    const text = `t = ${times[k].toFixed(2)} s, frame ${data.frames[k]}`;
    context.fillText(text, 12, 20);
    timeLabel.textContent = text;
    canvas.dataset.frame = String(data.frames[k]);
    setCursor(times[k]);
  }

  function show(index) {
    view.index = Math.max(0, Math.min(times.length - 1, index));
    scrub.value = String(view.index);
    draw();
  }

  scrub.addEventListener("input", () => show(+scrub.value));

  let dragging = null;
  canvas.addEventListener("pointerdown", (event) => {
    dragging = [event.clientX, event.clientY];
    canvas.setPointerCapture(event.pointerId);
  });
  canvas.addEventListener("pointermove", (event) => {
    if (dragging === null) return;
    view.yaw += (event.clientX - dragging[0]) * 0.01;
    view.pitch = Math.max(-1.55, Math.min(1.55, view.pitch + (event.clientY - dragging[1]) * 0.01));
    dragging = [event.clientX, event.clientY];
    draw();
  });
  canvas.addEventListener("pointerup", () => (dragging = null));
  canvas.addEventListener("wheel", (event) => {
    event.preventDefault();
    view.zoom = Math.max(0.2, Math.min(20, view.zoom * Math.exp(-event.deltaY * 0.001)));
    draw();
  }, { passive: false });

  // Play at the recording's own speed: the frame shown follows the clock, not the frame callbacks.
  let playing = null;
  function step(now) {
    if (playing === null) return;
    const t = times[playing.index0] + (now - playing.since) / 1000;
    let k = view.index;
    while (k + 1 < times.length && times[k + 1] <= t) k++;
    show(k);
    if (k + 1 >= times.length) stop();
    else requestAnimationFrame(step);
  }
  function stop() {
    playing = null;
    play.textContent = "Play";
  }
  play.addEventListener("click", () => {
    if (playing !== null) return stop();
    if (view.index + 1 >= times.length) show(0);
    playing = { since: performance.now(), index0: view.index };
    play.textContent = "Pause";
    requestAnimationFrame(step);
  });
  window.addEventListener("resize", draw);

  show(0);
  document.body.dataset.ready = "1";
})();
