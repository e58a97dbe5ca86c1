// The interactive page of the study's book: four sliders set the tendon inputs u1..u4 [N]; the page
// evaluates the full-data PINN (u -> q) and the platform's GVS forward kinematics (q -> poses) by
// itself, in float64, from the data that ccrlib.study.interactive writes into ccr_data.js
// (window.CCR_INTERACTIVE), and draws both arms, the object and the eight markers.
//
// The arithmetic follows ccrlib: the network is ShapeNetwork.physical (eqs. 20-22); the strains at
// the two Gauss points of each step give the Zanna increment of ccrlib.model.rod.RodStack.magnus,
// exponentiated as ccrlib.model.lie.exp_se3 does (the same series below theta^2 = series_t), and
// multiplied from each rod's base. What the page computed is written as JSON into
// <pre id="prediction"> (markers in metres), so that a test can compare it with Python.
//
// The drawing exaggerates the motion from the network's u = 0 shape (drawn light grey beneath), with
// one factor in the plane of that shape and one out of it, sized by default from the exact
// equilibria of the input grid (window.CCR_INTERACTIVE.motion); only what is drawn is exaggerated,
// never what is printed.
(function () {
  "use strict";

  const D = typeof window !== "undefined" ? window.CCR_INTERACTIVE : null;
  const $ = (id) => document.getElementById(id);

  // ---------------------------------------------------------------- 4x4 poses (row-major, 16 numbers)
  function fromRows(M) {
    const g = new Float64Array(16);
    for (let i = 0; i < 4; i++) for (let j = 0; j < 4; j++) g[4 * i + j] = M[i][j];
    return g;
  }
  function mul(a, b) {
    const c = new Float64Array(16);
    for (let i = 0; i < 4; i++) {
      for (let j = 0; j < 4; j++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += a[4 * i + k] * b[4 * k + j];
        c[4 * i + j] = s;
      }
    }
    return c;
  }
  const EYE = fromRows([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]);
  const position = (g) => [g[3], g[7], g[11]];

  // Taylor series in t = theta^2 of sin(th)/th, (1 - cos th)/th^2, (th - sin th)/th^3 (as in ccrlib.model.lie).
  const SER_A = [1.0, -1 / 6, 1 / 120, -1 / 5040, 1 / 362880, -1 / 39916800, 1 / 6227020800,
    -1 / 1307674368000, 1 / 355687428096000];
  const SER_B = [1 / 2, -1 / 24, 1 / 720, -1 / 40320, 1 / 3628800, -1 / 479001600, 1 / 87178291200,
    -1 / 20922789888000, 1 / 6402373705728000];
  const SER_C = [1 / 6, -1 / 120, 1 / 5040, -1 / 362880, 1 / 39916800, -1 / 6227020800,
    1 / 1307674368000, -1 / 355687428096000, 1 / 121645100408832000];
  function series(t, c) {
    let p = 1, s = 0;
    for (let i = 0; i < c.length; i++) { s += c[i] * p; p *= t; }
    return s;
  }

  // exp of a twist x = (w; v): R = (1 - b t) I + a W + b w w^T, p = ((1 - c t) I + b W + c w w^T) v.
  function expSE3(x, seriesT) {
    const w0 = x[0], w1 = x[1], w2 = x[2];
    const t = w0 * w0 + w1 * w1 + w2 * w2;
    let a, b, c;
    if (t < seriesT) {
      a = series(t, SER_A); b = series(t, SER_B); c = series(t, SER_C);
    } else {
      const th = Math.sqrt(t);
      a = Math.sin(th) / th; b = (1 - Math.cos(th)) / t; c = (th - Math.sin(th)) / (th * t);
    }
    const w = [w0, w1, w2];
    const W = [[0, -w2, w1], [w2, 0, -w0], [-w1, w0, 0]];
    const g = new Float64Array(16);
    for (let i = 0; i < 3; i++) {
      let p = 0;
      for (let j = 0; j < 3; j++) {
        const I = i === j ? 1 : 0;
        g[4 * i + j] = (1 - b * t) * I + a * W[i][j] + b * w[i] * w[j];
        p += ((1 - c * t) * I + b * W[i][j] + c * w[i] * w[j]) * x[3 + j];
      }
      g[4 * i + 3] = p;
    }
    g[15] = 1;
    return g;
  }

  // ---------------------------------------------------------------- the network (eqs. 20-22)
  function predict(u, data) {
    const N = (data || D).network;
    let x = u.map((ui, i) => 2 * (ui - N.u_min[i]) / (N.u_max[i] - N.u_min[i]) - 1);
    N.layers.forEach((layer, l) => {
      const y = layer.bias.map((b, i) => {
        let s = 0;
        const row = layer.weight[i];
        for (let j = 0; j < row.length; j++) s += row[j] * x[j];
        return s + b;
      });
      const last = l === N.layers.length - 1;
      x = last ? y : y.map((v) => (N.activation === "tanh" ? Math.tanh(v) : Math.max(v, 0)));
    });
    return x.map((v, i) => N.q_mean[i] + N.q_std[i] * v);
  }

  // ---------------------------------------------------------------- GVS forward kinematics
  // Returns, per rod, the poses of its stations relative to its base (g_rel), the steps' twists
  // (for drawing between stations) and the bases' world poses.
  function kinematics(q, K) {
    const qloc = [];
    for (let r = 0; r < K.R; r++) {
      const row = [];
      for (let k = 0; k < K.m; k++) {
        let s = 0;
        for (let j = 0; j < K.n; j++) s += q[j] * K.gather[j][r * K.m + k];
        row.push(s);
      }
      qloc.push(row);
    }
    const rods = [];
    for (let r = 0; r < K.R; r++) {
      const rel = [EYE], omegas = [];
      for (let k = 0; k < K.K; k++) {
        const h = K.h[r][k];
        const xi = [0, 1].map((gp) => K.phi[r][k][gp].map((basisRow, i) => {
          let s = 0;
          for (let j = 0; j < K.m; j++) s += basisRow[j] * qloc[r][j];
          return s + K.xi_star[i];
        }));
        const [x1, x2] = xi;
        // ad_{x1} x2 = (w1 x w2; v1 x w2 + w1 x v2)
        const cr = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
        const w1 = x1.slice(0, 3), v1 = x1.slice(3), w2 = x2.slice(0, 3), v2 = x2.slice(3);
        const adw = cr(w1, w2), adv = cr(v1, w2).map((val, i) => val + cr(w1, v2)[i]);
        const ad = adw.concat(adv);
        const cc = K.magnus_c * h * h;
        const omega = x1.map((val, i) => 0.5 * h * (val + x2[i]) + cc * ad[i]);
        omegas.push(omega);
        rel.push(mul(rel[k], expSE3(omega, K.series_t)));
      }
      const base = K.bases[r];
      const g0 = base.kind === "world" ? fromRows(base.pose) : expSE3(base.twist.map((i) => q[i]), K.series_t);
      rods.push({ base: g0, rel: rel, omegas: omegas });
    }
    return rods;
  }

  function framePose(rods, end) {
    const rod = rods[end.rod];
    let g = mul(rod.base, rod.rel[end.station]);
    if (end.offset) g = mul(g, fromRows(end.offset));
    return g;
  }

  function shape(q, data) {
    const K = (data || D).kinematics;
    const rods = kinematics(q, K);
    const markers = K.markers.map((e) => position(framePose(rods, e)));
    const gaps = K.connections.map((c) => {
      const a = framePose(rods, c.a), b = framePose(rods, c.b);
      const d = [a[3] - b[3], a[7] - b[7], a[11] - b[11]];
      // rotation angle of R_b^T R_a, from its skew part and trace (accurate for small angles)
      let tr = 0;
      const skew = [0, 0, 0];
      const Rt = (i, j) => { let s = 0; for (let k = 0; k < 3; k++) s += b[4 * k + i] * a[4 * k + j]; return s; };
      for (let i = 0; i < 3; i++) tr += Rt(i, i);
      skew[0] = Rt(2, 1) - Rt(1, 2); skew[1] = Rt(0, 2) - Rt(2, 0); skew[2] = Rt(1, 0) - Rt(0, 1);
      const angle = Math.atan2(0.5 * Math.hypot(...skew), 0.5 * (tr - 1));
      return { vector: d, distance: Math.hypot(...d), angle: angle, a: position(a), b: position(b) };
    });
    // Curves for drawing: each step subdivided as g_k exp(s Omega_k), s in (0, 1] (drawing only).
    const curves = rods.map((rod, r) => {
      const pts = [position(mul(rod.base, rod.rel[0]))];
      for (let k = 0; k < K.tips[r]; k++) {
        for (let s = 1; s <= 4; s++) {
          const g = s === 4 ? rod.rel[k + 1] : mul(rod.rel[k], expSE3(rod.omegas[k].map((v) => v * s / 4), K.series_t));
          pts.push(position(mul(rod.base, g)));
        }
      }
      return pts;
    });
    return { markers: markers, gaps: gaps, curves: curves };
  }

  // ---------------------------------------------------------------- exact equilibria on the grid
  let exactQ = null;
  function exactAt(u) {
    const E = D.exact;
    if (!E) return null;
    if (!exactQ) {
      const bin = atob(E.q);
      const view = new DataView(new ArrayBuffer(bin.length));
      for (let i = 0; i < bin.length; i++) view.setUint8(i, bin.charCodeAt(i));
      exactQ = new Float64Array(bin.length / 8);
      for (let i = 0; i < exactQ.length; i++) exactQ[i] = view.getFloat64(8 * i, true);
    }
    let index = 0;
    for (let i = 0; i < u.length; i++) {
      const vals = E.values[i];
      const k = vals.findIndex((v) => Math.abs(v - u[i]) <= 1e-9);
      if (k < 0) return null;
      index = index * vals.length + k;
    }
    return Array.from(exactQ.subarray(index * E.n, (index + 1) * E.n));
  }

  // ---------------------------------------------------------------- drawing (SVG, orthographic)
  const SVG_NS = "http://www.w3.org/2000/svg";
  const W = 1000, H = 560;                          // the view's viewBox
  // Named views, [azimuth, elevation] in degrees; 0 and 0 looks along +y at the x-z plane (the arms').
  // The default, from the front raised by 45 degrees, shows the most motion of them: screenshots at
  // u = (3, -2, 4, -1), (+-5, +-5, +-5, +-5), (0, 5, 0, -5), (5, 0, 0, 0), (0, 5, 0, 0) differ from
  // u = 0 in 9-13 % of the view's pixels there (the full-data PINN, 1280 px window), 6-12 % from
  // "oblique", 3-14 % from "front" (blind to the motion out of the plane), 2-4 % from "side" (the
  // arms hide each other).
  const VIEWS = { above: [0, 45], front: [0, 0], side: [90, 0], top: [0, 89], oblique: [30, 15] };
  const DEFAULT_VIEW = "above";
  const view = { azimuth: VIEWS[DEFAULT_VIEW][0], elevation: VIEWS[DEFAULT_VIEW][1] };
  let rest = null;      // the network's shape at u = 0: the drawn motion is measured from it
  let frame = null;     // the 3D centre, scale [viewBox units per m] and 2D offset, fitted by fit()

  // Screen right and up of the current view: right = (cos az, sin az, 0), depth = (-sin az, cos az, 0),
  // up = cos(el) z + sin(el) depth.
  function screenAxes() {
    const az = view.azimuth * Math.PI / 180, elv = view.elevation * Math.PI / 180;
    return { right: [Math.cos(az), Math.sin(az), 0],
      up: [-Math.sin(elv) * Math.sin(az), Math.sin(elv) * Math.cos(az), Math.cos(elv)] };
  }
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];

  function project(p, A) {
    const x = [p[0] - frame.c[0], p[1] - frame.c[1], p[2] - frame.c[2]];
    return [W / 2 + frame.s * (dot(A.right, x) - frame.dr), H / 2 - frame.s * (dot(A.up, x) - frame.du)];
  }

  // The shapes the view makes room for: u = 0 and the corners of the input box, where the largest
  // motions are (D.motion's largest ones sit at corners); the network's, computed once.
  let extremes = null;
  function extremeShapes() {
    if (!extremes) {
      const ranges = D.kinematics.input_ranges;
      extremes = [];
      for (let c = 0; c < (1 << ranges.length); c++) {
        extremes.push(shape(predict(ranges.map(([lo, hi], i) => ((c >> i) & 1 ? hi : lo)))));
      }
    }
    return extremes;
  }

  // Centre and scale for the current view: the drawn shapes at u = 0 and at the corners of the input
  // box (exaggerated by k) as large as the viewBox allows. Kept while the inputs move (and while
  // dragging), so that the motion shows as motion.
  function fit(k) {
    const A = screenAxes();
    const all = rest.curves.flat();
    const c = [0, 1, 2].map((j) => 0.5 * (Math.min(...all.map((p) => p[j])) + Math.max(...all.map((p) => p[j]))));
    const drawn = all.concat(...extremeShapes().map((sh) => exaggerate(sh, k).curves.flat()));
    const r = drawn.map((p) => dot(A.right, [p[0] - c[0], p[1] - c[1], p[2] - c[2]]));
    const u = drawn.map((p) => dot(A.up, [p[0] - c[0], p[1] - c[1], p[2] - c[2]]));
    // viewBox units kept free around the drawing, and on its right for the markers' names (the red
    // note at the top left shares the room the extreme shapes need, which they seldom fill)
    const margin = 24, names = 80;
    const wide = Math.max(...r) - Math.min(...r), high = Math.max(...u) - Math.min(...u);
    const s = Math.min((W - 2 * margin - names) / Math.max(wide, 1e-3), (H - 2 * margin) / Math.max(high, 1e-3));
    // the drawing's centre at the viewBox's, moved left by half the names' room
    frame = { c: c, s: s, dr: 0.5 * (Math.max(...r) + Math.min(...r)) + 0.5 * names / s, du: 0.5 * (Math.max(...u) + Math.min(...u)),
      floor: Math.min(...all.map((p) => p[2])) };
  }

  function el(name, attrs, text) {
    const e = document.createElementNS(SVG_NS, name);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  }

  const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c"];
  const ROD_WIDTH = 26;          // viewBox units; the exact equilibrium's dashed band is wider, underneath

  function magnified(curve, gaps, factor) {
    // The object's curve with its ends pushed away from the arms' tips by (factor - 1) x gap,
    // blended linearly along it: the gaps become visible, the rest of the shape barely moves.
    const n = curve.length - 1;
    return curve.map((p, i) => {
      const s = i / n;
      return p.map((v, j) => v - (factor - 1) * ((1 - s) * gaps[0].vector[j] + s * gaps[1].vector[j]));
    });
  }

  // The default exaggeration of one part of the motion: the largest of 1, 2, 5, 10, 20, ... that draws
  // its largest displacement over the input grid (exact equilibria, D.motion) at no more than a fifth
  // of the u = 0 shape's span (so at 8-20 % of it; 1 where the motion is that large already).
  function autoFactor(largest, span) {
    const target = 0.2 * span / largest;
    if (!(target > 1)) return 1;
    const p = Math.pow(10, Math.floor(Math.log10(target)));
    return [5, 2, 1].map((m) => m * p).find((v) => v <= target);
  }

  function autoFactors() {
    const M = D.motion;
    return { inPlane: autoFactor(M.in_plane_m, M.span_m), outOfPlane: autoFactor(M.out_of_plane_m, M.span_m) };
  }

  // Drawn points: p0 + k_in d_in + k_out d_out, with d = p - p0 the displacement from the network's
  // u = 0 shape p0 split along the normal n of that shape's plane (d_out = (d.n) n). The two parts get
  // their own factors because the closed chain is much stiffer in its plane than out of it (D.motion:
  // its largest motion in the plane is a tenth of that out of it on the paper's platform), so one
  // factor would leave the motion in the plane hardly visible.
  function exaggerate(sh, k) {
    if (k.inPlane === 1 && k.outOfPlane === 1) return sh;
    const n = D.motion.normal;
    const mv = (p, p0) => {
      const d = [p[0] - p0[0], p[1] - p0[1], p[2] - p0[2]];
      const dn = dot(d, n);
      return p0.map((v, j) => v + k.inPlane * (d[j] - dn * n[j]) + k.outOfPlane * dn * n[j]);
    };
    return {
      markers: sh.markers.map((p, i) => mv(p, rest.markers[i])),
      curves: sh.curves.map((c, r) => c.map((p, i) => mv(p, rest.curves[r][i]))),
      gaps: sh.gaps,
    };
  }

  function draw(net, exact, gapFactor, k) {
    const svg = $("ccr-view");
    while (svg.firstChild) svg.removeChild(svg.firstChild);
    const A = screenAxes();
    const xy = (p) => project(p, A).map((v) => v.toFixed(2)).join(",");
    svg.appendChild(el("rect", { x: 0, y: 0, width: W, height: H, fill: "#ffffff" }));
    const defs = svg.appendChild(el("defs", {}));
    const head = defs.appendChild(el("marker", { id: "ccr-arrow", viewBox: "0 0 10 10", refX: 8, refY: 5,
      markerWidth: 5, markerHeight: 5, orient: "auto-start-reverse" }));
    head.appendChild(el("path", { d: "M0,0 L10,5 L0,10 z", fill: "#7a0019" }));
    const K = D.kinematics;
    const line = (pts, attrs) => svg.appendChild(el("polyline", Object.assign({ points: pts.map(xy).join(" "), fill: "none",
      "stroke-linecap": "round", "stroke-linejoin": "round" }, attrs)));
    // axes at the floor (a reference for the rotation)
    const axisLen = 0.05;
    [[1, 0, 0, "x"], [0, 1, 0, "y"], [0, 0, 1, "z"]].forEach(([a, b, c, name]) => {
      const o = [frame.c[0], frame.c[1], frame.floor];
      const tip = [o[0] + axisLen * a, o[1] + axisLen * b, o[2] + axisLen * c];
      line([o, tip], { stroke: "#999", "stroke-width": 2 });
      const [tx, ty] = project(tip, A);
      svg.appendChild(el("text", { x: tx + 4, y: ty, "font-size": 18, fill: "#777" }, name));
    });
    // the u = 0 shape, light grey, under everything: where the platform starts from
    rest.curves.forEach((c) => line(c, { stroke: "#d4d4d4", "stroke-width": ROD_WIDTH }));
    rest.markers.forEach((p) => {
      const [x, y] = project(p, A);
      svg.appendChild(el("circle", { cx: x, cy: y, r: 6, fill: "#bdbdbd" }));
    });
    const netShown = { markers: net.markers, gaps: net.gaps, curves: net.curves.map((c, r) =>
      (gapFactor > 1 && K.bases[r].kind === "free" ? magnified(c, net.gaps, gapFactor) : c)) };
    const n = exaggerate(netShown, k);
    const e = exact ? exaggerate(exact, k) : null;
    // the exact equilibrium: a black dashed band wider than the rods, underneath them, so that it shows
    // as a dashed outline where the two agree and as a dashed line of its own where they part
    if (e) e.curves.forEach((c) => line(c, { stroke: "#111", "stroke-width": ROD_WIDTH + 10, "stroke-dasharray": "14 10",
      "stroke-linecap": "butt" }));
    n.curves.forEach((c, r) => line(c, { stroke: COLORS[r % COLORS.length], "stroke-width": ROD_WIDTH }));
    // each marker's (drawn) motion from u = 0, where it is long enough to show
    n.markers.forEach((p, i) => {
      const [x0, y0] = project(rest.markers[i], A), [x1, y1] = project(p, A);
      const len = Math.hypot(x1 - x0, y1 - y0), stop = (len - 10) / len;       // the head just outside the marker
      if (len > 16) {
        svg.appendChild(el("line", { x1: x0, y1: y0, x2: x0 + stop * (x1 - x0), y2: y0 + stop * (y1 - y0),
          stroke: "#7a0019", "stroke-width": 3, "marker-end": "url(#ccr-arrow)" }));
      }
    });
    if (e) {
      e.markers.forEach((p) => {
        const [x, y] = project(p, A);
        svg.appendChild(el("circle", { cx: x, cy: y, r: 13, fill: "none", stroke: "#111", "stroke-width": 3 }));
      });
    }
    n.markers.forEach((p, i) => {
      const [x, y] = project(p, A);
      svg.appendChild(el("circle", { cx: x, cy: y, r: 8, fill: "#d62728", stroke: "#fff", "stroke-width": 2 }));
      svg.appendChild(el("text", { x: x + 14, y: y - 10, "font-size": 20, fill: "#444" }, K.marker_names[i]));
    });
    const notes = [];
    if (k.inPlane !== 1 || k.outOfPlane !== 1) {
      notes.push(`motion from u = 0 drawn ×${k.inPlane} in the arms' plane, ×${k.outOfPlane} out of it`);
    }
    if (gapFactor > 1) notes.push(`closure gaps magnified ×${gapFactor}`);
    notes.forEach((t, i) => svg.appendChild(el("text", { x: 14, y: 30 + 26 * i, "font-size": 22, fill: "#b00" }, t)));
  }

  // ---------------------------------------------------------------- page state
  const names = () => D.kinematics.input_names;
  // The inputs the page computes at: what the number boxes show. The sliders only approximate them
  // (a range input rounds its value to its step, 0.05 N: 1.234 would sit at 1.25).
  let current = null;

  function readInputs() {
    return current.slice();
  }

  // A plain decimal number ("1", "-2.5", ".5", "1e-3"); Number() would also take "" (as 0), "0x2"
  // (as 2), "Infinity" and " ", none of which a link or a box means.
  const DECIMAL = /^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$/;
  function parseNumber(text) {
    const t = String(text).trim();
    return DECIMAL.test(t) ? Number(t) : null;
  }

  // The value of ?u=: exactly n decimal numbers separated by commas -> { u }, else -> { error }.
  function parseInputs(raw, n) {
    const parts = raw.split(",").map(parseNumber);
    if (parts.length !== n || parts.some((v) => v === null || !Number.isFinite(v))) {
      return { error: `?u= needs ${n} comma-separated decimal numbers, got "${raw}": ignored, the inputs start at 0` };
    }
    return { u: parts };
  }

  // The value of ?view=: a named view or "azimuth,elevation" in degrees -> { view: [az, el] }, else -> { error }.
  function parseView(raw) {
    if (Object.prototype.hasOwnProperty.call(VIEWS, raw)) return { view: VIEWS[raw] };
    const parts = raw.split(",").map(parseNumber);
    if (parts.length !== 2 || parts.some((v) => v === null || !Number.isFinite(v))) {
      return { error: `?view= needs one of ${Object.keys(VIEWS).join(", ")} or azimuth,elevation in degrees, ` +
        `got "${raw}": ignored, the view starts ${DEFAULT_VIEW}` };
    }
    return { view: [parts[0], Math.min(89, Math.max(-89, parts[1]))] };
  }

  function parseQuery() {
    const query = new URLSearchParams(window.location.search);
    const u = query.get("u"), v = query.get("view");
    return { u: u === null ? null : parseInputs(u, names().length), view: v === null ? null : parseView(v) };
  }

  function setInputs(u) {
    const notes = [];
    current = names().map((n, i) => {
      const [lo, hi] = D.kinematics.input_ranges[i];
      let v = u[i];
      if (v < lo || v > hi) { notes.push(`${n} = ${v} is outside [${lo}, ${hi}] N and was clipped`); v = Math.min(Math.max(v, lo), hi); }
      $(n).value = String(v);
      $(n + "-value").value = String(v);
      return v;
    });
    return notes;
  }

  // A number box edited: its value if it is a decimal number, else it is put back, with a note.
  function boxChanged() {
    const notes = [];
    const u = names().map((n, i) => {
      const v = parseNumber($(n + "-value").value);
      if (v === null) { notes.push(`${n}: "${$(n + "-value").value}" is not a decimal number; kept ${current[i]}`); return current[i]; }
      return v;
    });
    return notes.concat(setInputs(u));
  }

  // The exaggeration the view draws with: the boxes' factors (at least 1), or 1 and 1 when unticked.
  function drawnFactors() {
    if (!$("ccr-motion").checked) return { inPlane: 1, outOfPlane: 1 };
    const read = (id) => Math.max(1, parseNumber($(id).value) || 1);
    return { inPlane: read("ccr-motion-in"), outOfPlane: read("ccr-motion-out") };
  }

  const mm = (m) => (1e3 * m).toFixed(2);

  function update(notes) {
    const u = readInputs();
    const q = predict(u);
    const net = shape(q);
    const qe = $("ccr-exact").checked ? exactAt(u) : null;
    const exact = qe ? shape(qe) : null;
    const factor = $("ccr-magnify").checked ? Math.max(1, Number($("ccr-magnify-factor").value) || 1) : 1;
    const k = drawnFactors();
    draw(net, exact, factor, k);
    const closure = net.gaps.map((g) => 1e6 * g.distance);
    const moved = net.markers.map((p, i) => Math.hypot(...p.map((v, j) => v - rest.markers[i][j])));
    const most = moved.indexOf(Math.max(...moved));
    const lines = [];
    lines.push(`Network (full-data PINN): the markers have moved up to ${mm(moved[most])} mm from u = 0 ` +
      `(${D.kinematics.marker_names[most]}); closure gaps ${closure.map((c) => c.toFixed(2)).join(" µm and ")} µm ` +
      `(angles ${net.gaps.map((g) => (1e6 * g.angle).toFixed(1)).join(" and ")} µrad) at the two connections.`);
    let exactInfo = null;
    if (qe) {
      const d = net.markers.map((p, i) => Math.hypot(...p.map((v, j) => v - exact.markers[i][j])));
      const rms = Math.sqrt(d.reduce((s, v) => s + v * v, 0) / d.length);
      exactInfo = { q: qe, markers: exact.markers, marker_error_mm: d.map((v) => 1e3 * v), rms_mm: 1e3 * rms };
      lines.push(`Exact equilibrium (dashed black): marker error of the network RMS ${(1e3 * rms).toFixed(4)} mm, ` +
        `largest ${(1e3 * Math.max(...d)).toFixed(4)} mm.`);
    } else if ($("ccr-exact").checked) {
      lines.push("The exact equilibrium is shown when every input sits on the grid " +
        `(${D.exact.values[0].length} values per input, ${D.exact.values[0][1] - D.exact.values[0][0]} N apart): ` +
        "use “Snap to the grid”.");
    }
    lines.push(k.inPlane === 1 && k.outOfPlane === 1 ? "The view draws the motion at its true size." :
      `The view draws the motion from u = 0 exaggerated (×${k.inPlane} in the arms' plane, ×${k.outOfPlane} out of it); ` +
      "the numbers here and below are never exaggerated.");
    (notes || []).forEach((n) => lines.push(n));
    $("ccr-readout").textContent = lines.join("\n");
    $("prediction").textContent = JSON.stringify({
      u: u, q: q, markers: net.markers, closure_um: closure,
      closure_angle_urad: net.gaps.map((g) => 1e6 * g.angle), exact: exactInfo,
    });
    try {
      const url = new URL(window.location.href);
      url.searchParams.set("u", u.join(","));
      url.searchParams.set("view", `${view.azimuth},${view.elevation}`);
      window.history.replaceState(null, "", url.toString());
    } catch (e) { /* file:// pages may refuse; the sliders still work */ }
  }

  function snap() {
    const E = D.exact;
    const u = readInputs().map((v, i) => E.values[i].reduce((best, x) => (Math.abs(x - v) < Math.abs(best - v) ? x : best)));
    update(setInputs(u));
  }

  function setView(az, elv) {
    view.azimuth = az;
    view.elevation = Math.min(89, Math.max(-89, elv));
  }

  // What the page says about the motion, from D.motion (exact equilibria on the grid, true sizes).
  function motionNote(auto) {
    const M = D.motion, U = (u) => `(${u.join(", ")})`;
    return `Over the input grid, the exact equilibria move the platform at most ${mm(M.largest_m)} mm from its ` +
      `u = 0 shape (at u = ${U(M.largest_u)} N); out of the arms' plane at most ${mm(M.out_of_plane_m)} mm, in it at most ` +
      `${mm(M.in_plane_m)} mm (at u = ${U(M.in_plane_u)} N), on a platform ${(1e3 * M.span_m).toFixed(0)} mm across. ` +
      `The view's default exaggeration, ×${auto.inPlane} in the plane and ×${auto.outOfPlane} out of it, draws each of ` +
      "these largest motions at about a fifth of that span.";
  }

  function init() {
    const app = $("ccr-app");
    if (!app) return;
    if (!D) {
      app.textContent = "This build of the book has no full-data PINN (results/models/pinn_full.pt): run notebook 04 first.";
      return;
    }
    $("ccr-source").textContent = D.source;
    rest = shape(predict(names().map(() => 0)));
    const auto = autoFactors();
    $("ccr-motion-in").value = String(auto.inPlane);
    $("ccr-motion-out").value = String(auto.outOfPlane);
    $("ccr-motion-note").textContent = motionNote(auto);
    current = names().map(() => 0);
    const refit = () => { fit(drawnFactors()); update(); };
    names().forEach((n, i) => {
      $(n).addEventListener("input", () => { $(n + "-value").value = $(n).value; current[i] = Number($(n).value); update(); });
      $(n + "-value").addEventListener("change", () => update(boxChanged()));
    });
    ["ccr-exact", "ccr-magnify", "ccr-magnify-factor"].forEach((id) => $(id).addEventListener("input", () => update()));
    ["ccr-motion", "ccr-motion-in", "ccr-motion-out"].forEach((id) => $(id).addEventListener("input", refit));
    $("ccr-motion-auto").addEventListener("click", () => {
      $("ccr-motion-in").value = String(auto.inPlane);
      $("ccr-motion-out").value = String(auto.outOfPlane);
      $("ccr-motion").checked = true;
      refit();
    });
    $("ccr-snap").addEventListener("click", snap);
    $("ccr-reset").addEventListener("click", () => update(setInputs(names().map(() => 0))));
    Object.entries(VIEWS).forEach(([name, [az, elv]]) =>
      $("ccr-" + name).addEventListener("click", () => { setView(az, elv); refit(); }));
    const svg = $("ccr-view");
    let drag = null;
    // While dragging, the scale stays (the shape turns, it does not breathe); refitted when let go.
    svg.addEventListener("pointerdown", (e) => { drag = [e.clientX, e.clientY]; svg.setPointerCapture(e.pointerId); });
    svg.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag[0], dy = e.clientY - drag[1];
      drag = [e.clientX, e.clientY];
      setView(view.azimuth + 0.4 * dx, view.elevation + 0.4 * dy);
      update();
    });
    svg.addEventListener("pointerup", () => { drag = null; refit(); });
    svg.addEventListener("keydown", (e) => {
      const step = { ArrowLeft: [-5, 0], ArrowRight: [5, 0], ArrowUp: [0, 5], ArrowDown: [0, -5] }[e.key];
      if (step) { e.preventDefault(); setView(view.azimuth + step[0], view.elevation + step[1]); refit(); }
    });
    const query = parseQuery();
    const notes = [];
    if (query.u && query.u.error) notes.push(query.u.error);
    if (query.view && query.view.error) notes.push(query.view.error);
    if (query.view && query.view.view) setView(query.view.view[0], query.view.view[1]);
    notes.push(...setInputs(query.u && query.u.u ? query.u.u : names().map(() => 0)));
    fit(drawnFactors());
    update(notes);
  }

  if (typeof module !== "undefined" && module.exports) {
    // Node (the tests): the arithmetic alone, for data passed in.
    module.exports = { predict: predict, shape: shape, expSE3: expSE3, parseInputs: parseInputs };
  } else if (document.readyState === "loading") {
    document.addEventListener("DOMContentLoaded", init);
  } else {
    init();
  }
})();
