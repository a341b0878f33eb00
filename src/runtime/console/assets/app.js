// modalrt console: one WebSocket for everything the rig sends; plain Canvas drawing. The
// state is kept in window.modalrt (the tests read it there).
'use strict';
const M = window.modalrt = {
  hello: null, channels: [], points: [], gaps: [], marks: [], spectra: null, processes: null,
  params: null, designer: null, action: null, lastApply: null, events: [], received: {},
  peaks: [], paused: false, pausedAt: null, span: 2, yscale: null, shown: new Set(['acc', 'stack']),
  lagged: false, keepSeconds: 30,
};
const $ = (id) => document.getElementById(id);
const params = new URLSearchParams(location.search);
if (params.get('token')) {
  sessionStorage.setItem('modalrt-token', params.get('token'));
  history.replaceState(null, '', location.pathname);
}
const token = () => sessionStorage.getItem('modalrt-token') || '';
const fmt = (x, d = 1) => (x === null || x === undefined || !isFinite(x)) ? '–' : Number(x).toFixed(d);
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;' }[c]));
function rows(tbody, list) { tbody.innerHTML = list.map((r) => '<tr>' + r.map((c) => '<td>' + c + '</td>').join('') + '</tr>').join(''); }
function event(text, cls) {
  M.events.push(text);
  if (M.events.length > 100) M.events.shift();
  const li = document.createElement('li');
  li.textContent = new Date().toLocaleTimeString() + ' ' + text;
  if (cls) li.className = cls;
  $('events').prepend(li);
  while ($('events').children.length > 100) $('events').lastChild.remove();
}

// ---- the connection ----
function connect() {
  const ws = new WebSocket((location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws');
  ws.onopen = () => { $('conn').textContent = 'live'; $('conn').className = 'ok'; };
  ws.onclose = () => { $('conn').textContent = 'disconnected, retrying'; $('conn').className = 'bad'; setTimeout(connect, 1000); };
  ws.onmessage = (e) => {
    const m = JSON.parse(e.data);
    M.received[m.type] = (M.received[m.type] || 0) + 1;
    const on = handlers[m.type];
    if (on) on(m);
  };
}
const handlers = {
  hello(m) {
    M.hello = m; $('rig').textContent = m.rig;
    $('mode').textContent = m.read_only ? 'read-only' : (token() ? 'actions enabled' : 'no token: actions will be refused');
    if (m.read_only) document.querySelectorAll('.act').forEach((e) => e.remove());
  },
  strip: onStrip,
  spectra(m) { M.spectra = m; drawSpectra(); },
  processes(m) { M.processes = m; drawProcesses(); },
  params(m) { M.params = m; drawParams(); },
  designer(m) { M.designer = m; drawDesigner(); },
  action: onAction,
  log(m) { M.log = m; drawLog(); },
  refused(m) { event('refused ' + m.op + ': ' + m.error, 'bad'); },
  lagged(m) { M.lagged = true; event('this page fell behind: ' + m.messages + ' messages lost', 'warn'); },
};

// ---- strip charts ----
function onStrip(m) {
  if (!M.channels.length && m.channels.length) { M.channels = m.channels; channelBoxes(); }
  M.decimate = m.decimate;
  const last = M.points.length ? M.points[M.points.length - 1][0] : -1;
  const fresh = m.points.filter((p) => p[0] > last);
  if (M.lagged && fresh.length && last >= 0) {
    // messages this page missed: the stretch they held is a gap here
    M.gaps.push([last + 1, fresh[0][0] - last - 1, 'page']);
    M.lagged = false;
  }
  for (const p of fresh) M.points.push(p);
  for (const g of m.gaps) if (!M.gaps.some((h) => h[0] === g[0])) M.gaps.push(g);
  for (const k of m.marks) if (!M.marks.some((h) => h[0] === k[0])) M.marks.push(k);
  const newest = M.points.length ? M.points[M.points.length - 1][0] : 0;
  const oldest = newest - M.keepSeconds * (M.hello ? M.hello.fs : 10000);
  let cut = 0;
  while (cut < M.points.length && M.points[cut][0] < oldest) cut++;
  if (cut) M.points.splice(0, cut);
  M.gaps = M.gaps.filter((g) => g[0] + g[1] >= oldest || g === M.gaps[M.gaps.length - 1]);
  $('strip-info').textContent = `seq ${newest}, every ${m.decimate}th sample, ${m.lost} samples lost to the console`;
}
function channelBoxes() {
  $('channels').innerHTML = M.channels.map((c, i) =>
    `<label class="ch"><input type="checkbox" data-ch="${esc(c)}" ${M.shown.has(c) ? 'checked' : ''}><span style="color:${color(i)}">${esc(c)}</span></label>`).join(' ');
  $('channels').querySelectorAll('input').forEach((b) => b.onchange = () => {
    if (b.checked) M.shown.add(b.dataset.ch); else M.shown.delete(b.dataset.ch);
  });
}
function color(i) { return ['#1f77b4', '#d62728', '#2ca02c', '#9467bd', '#ff7f0e', '#8c564b', '#e377c2', '#17becf', '#7f7f7f', '#bcbd22'][i % 10]; }
function visibleSegments() {
  // the points in view, split where a sample stretch is missing (never bridged by a line)
  const fs = M.hello ? M.hello.fs : 10000;
  const end = M.paused ? M.pausedAt : (M.points.length ? M.points[M.points.length - 1][0] : 0);
  const start = end - M.span * fs;
  const segs = []; let cur = [];
  for (const p of M.points) {
    if (p[0] < start || p[0] > end) continue;
    if (cur.length && p[0] - cur[cur.length - 1][0] > M.decimate) { segs.push(cur); cur = []; }
    cur.push(p);
  }
  if (cur.length) segs.push(cur);
  return { start, end, segs };
}
M.visibleSegments = visibleSegments;
function drawStrip() {
  const cv = $('strip'), g = cv.getContext('2d'), W = cv.width, H = cv.height, L = 60;
  g.clearRect(0, 0, W, H);
  const { start, end, segs } = visibleSegments();
  const idx = M.channels.map((c, i) => [c, i]).filter(([c]) => M.shown.has(c));
  let lo = Infinity, hi = -Infinity;
  for (const s of segs) for (const p of s) for (const [, i] of idx) { const v = p[i + 1]; if (Number.isFinite(v)) { lo = Math.min(lo, v); hi = Math.max(hi, v); } }
  if (!isFinite(lo)) { lo = -1; hi = 1; }
  if (M.yscale) { const c = (lo + hi) / 2; lo = c - M.yscale; hi = c + M.yscale; }
  if (hi - lo < 1e-12) { hi += 1e-6; lo -= 1e-6; }
  const x = (s) => L + (W - L - 10) * (s - start) / Math.max(1, end - start);
  const y = (v) => 10 + (H - 30) * (hi - v) / (hi - lo);
  axes(g, W, H, L, lo, hi, y);
  g.fillStyle = 'rgba(200,40,40,0.12)';
  for (const [a, n] of M.gaps) if (a + n >= start && a <= end) g.fillRect(x(a), 10, Math.max(2, x(a + n) - x(a)), H - 30);
  g.strokeStyle = '#888'; g.setLineDash([4, 3]); g.fillStyle = '#333';
  for (const [s, v] of M.marks) if (s >= start && s <= end) { g.beginPath(); g.moveTo(x(s), 10); g.lineTo(x(s), H - 20); g.stroke(); g.fillText('v' + v, x(s) + 3, 20); }
  g.setLineDash([]);
  for (const [c, i] of idx) {
    g.strokeStyle = color(i); g.beginPath();
    for (const s of segs) {
      let pen = false;
      for (const p of s) { const v = p[i + 1]; if (!Number.isFinite(v)) { pen = false; continue; } if (pen) g.lineTo(x(p[0]), y(v)); else { g.moveTo(x(p[0]), y(v)); pen = true; } }
    }
    g.stroke();
  }
  g.fillStyle = '#333';
  g.fillText(`seq ${Math.round(start)} … ${Math.round(end)}  (${M.span} s)`, L, H - 5);
}
function axes(g, W, H, L, lo, hi, y) {
  g.strokeStyle = '#ccc'; g.fillStyle = '#555'; g.font = '11px sans-serif';
  for (let k = 0; k <= 4; k++) { const v = lo + (hi - lo) * k / 4; g.beginPath(); g.moveTo(L, y(v)); g.lineTo(W - 10, y(v)); g.stroke(); g.fillText(v.toPrecision(3), 4, y(v) + 4); }
}
$('pause').onclick = () => { M.paused = !M.paused; M.pausedAt = M.points.length ? M.points[M.points.length - 1][0] : 0; $('pause').textContent = M.paused ? 'resume' : 'pause'; };
$('span').onchange = () => { M.span = Number($('span').value); };
$('zoom-in').onclick = () => { M.yscale = (M.yscale || currentHalfRange()) / 2; };
$('zoom-out').onclick = () => { M.yscale = (M.yscale || currentHalfRange()) * 2; };
$('zoom-auto').onclick = () => { M.yscale = null; };
$('strip').onwheel = (e) => { e.preventDefault(); const s = [0.5, 1, 2, 5, 10, 20]; let i = s.indexOf(M.span); i = Math.max(0, Math.min(s.length - 1, i + (e.deltaY > 0 ? 1 : -1))); M.span = s[i]; $('span').value = String(s[i]); };
function currentHalfRange() { return 1; }

// ---- spectra ----
function modeFreqs() {
  const v = M.lastApply && M.lastApply.verdict;
  if (v && v.modes) return v.modes.map((m) => [m.mode, m.freq_hz]);
  return referencePeaks();
}
// before an apply: the reference FRF's resonances — a bin that is the largest within ±10 %
// and 10 dB above that stretch's median, the six lowest
function referencePeaks() {
  const r = M.spectra && M.spectra.reference; if (!r) return [];
  const key = r.version + ':' + r.segments;
  if (M.peakCache && M.peakCache.key === key) return M.peakCache.peaks;
  const out = [], db = r.frf_db, n = db.length;
  for (let k = 1; k < n && out.length < 6; k++) {
    const v = db[k]; if (r.freqs[k] < 2 || !Number.isFinite(v)) continue;
    const lo = Math.floor(k / 1.1), hi = Math.min(n - 1, Math.ceil(k * 1.1));
    const near = []; let top = true;
    for (let j = lo; j <= hi && top; j++) if (Number.isFinite(db[j])) { near.push(db[j]); if (db[j] > v) top = false; }
    if (!top) continue;
    near.sort((x, y) => x - y);
    if (v - near[Math.floor(near.length / 2)] >= 10 && !out.some(([, g]) => g > r.freqs[k] / 1.1)) out.push([out.length + 1, r.freqs[k]]);
  }
  M.peakCache = { key, peaks: out };
  return out;
}
function peakDb(e, f0) {
  let best = -Infinity;
  e.freqs.forEach((f, k) => { if (f >= f0 * 0.97 && f <= f0 * 1.03 && Number.isFinite(e.frf_db[k])) best = Math.max(best, e.frf_db[k]); });
  return isFinite(best) ? best : null;
}
function drawSpectra() {
  const s = M.spectra; if (!s) return;
  const cur = s.current, ref = s.reference;
  $('spectra-info').textContent = cur ? `version ${cur.version}: ${cur.segments} segments of ${s.nperseg}` + (ref ? `; reference: version ${ref.version}, ${ref.segments} segments` : '') : 'waiting for a full segment';
  const modes = modeFreqs();
  const db = (e) => e.psd.map((p) => 10 * Math.log10(Math.max(p, 1e-30)));
  logPlot($('psd'), [[ref, ref && db(ref), '#aaa'], [cur, cur && db(cur), '#1f77b4']], modes, 'dB');
  logPlot($('frf'), [[ref, ref && ref.frf_db, '#aaa'], [cur, cur && cur.frf_db, '#d62728']], modes, 'dB');
  logPlot($('coh'), [[cur, cur && cur.coherence, '#2ca02c']], modes, '', [0, 1]);
  M.peaks = modes.map(([m, f]) => {
    const r = ref ? peakDb(ref, f) : null, n = cur ? peakDb(cur, f) : null;
    return { mode: m, f, ref_db: r, now_db: n, change_db: (r !== null && n !== null) ? n - r : null };
  });
  rows($('peaks').tBodies[0], M.peaks.map((p) => [p.mode, fmt(p.f, 2), fmt(p.ref_db), fmt(p.now_db), fmt(p.change_db)]));
}
function logPlot(cv, series, modes, unit, fixed) {
  const g = cv.getContext('2d'), W = cv.width, H = cv.height, L = 44, f0 = 1, f1 = 2000;
  g.clearRect(0, 0, W, H);
  let lo = Infinity, hi = -Infinity;
  for (const [e, v] of series) if (e) e.freqs.forEach((f, k) => { if (f >= f0 && Number.isFinite(v[k])) { lo = Math.min(lo, v[k]); hi = Math.max(hi, v[k]); } });
  if (fixed) [lo, hi] = fixed;
  if (!isFinite(lo)) return;
  if (hi - lo < 1e-9) hi = lo + 1;
  const x = (f) => L + (W - L - 8) * Math.log10(f / f0) / Math.log10(f1 / f0);
  const y = (v) => 6 + (H - 20) * (hi - v) / (hi - lo);
  axes(g, W, H, L, lo, hi, y);
  for (const d of [1, 10, 100, 1000]) { g.fillText(d + ' Hz', x(d) + 2, H - 3); }
  g.strokeStyle = '#bbb'; g.setLineDash([3, 3]);
  for (const [m, f] of modes) { g.beginPath(); g.moveTo(x(f), 6); g.lineTo(x(f), H - 14); g.stroke(); g.fillText('' + m, x(f) + 2, 16); }
  g.setLineDash([]);
  for (const [e, v, c] of series) {
    if (!e) continue;
    g.strokeStyle = c; g.beginPath(); let pen = false;
    e.freqs.forEach((f, k) => { if (f < f0) return; if (!Number.isFinite(v[k])) { pen = false; return; } if (pen) g.lineTo(x(f), y(v[k])); else { g.moveTo(x(f), y(v[k])); pen = true; } });
    g.stroke();
  }
}

// ---- processes ----
function drawProcesses() {
  const p = M.processes; const floor = p.floor;
  $('floor').innerHTML = floor ? `machine floor: ${fmt(100 * floor.miss_fraction, 3)} % misses (${esc(floor.from)})` : '<span class="warn">no floor measured within the hour: run <code>modalrt doctor</code></span>';
  rows($('procs').tBodies[0], p.status.map((s) => {
    const frac = s.cycles ? s.misses / s.cycles : 0;
    const vs = floor && floor.miss_fraction > 0 ? fmt(frac / floor.miss_fraction, 2) : '–';
    const st = Object.entries(s.stages || {}).map(([n, x]) => `${esc(n)} ${fmt(x.p50_ns / 1e3)}/${fmt(x.p99_ns / 1e3)}/${fmt(x.max_ns / 1e3)}`).join('<br>');
    return [esc(s.source), s.cycles, `${s.misses} (${fmt(100 * frac, 3)} %)`, vs, s.watchdog ? '<span class="bad">on</span>' : 'off', s.restarts, s.gaps, st];
  }));
  const io = p.status.find((s) => s.link);
  $('link').innerHTML = io ? '<h3>cRIO link</h3>' + Object.entries(io.link).map(([k, v]) => `${esc(k)} ${v}`).join(' · ') : '';
  const h = p.histogram, cv = $('hist'), g = cv.getContext('2d');
  g.clearRect(0, 0, cv.width, cv.height);
  const max = Math.max(1, ...h.counts), bw = (cv.width - 40) / h.counts.length;
  g.fillStyle = '#7aa7e9';
  h.counts.forEach((c, i) => { const hh = (cv.height - 20) * Math.log1p(c) / Math.log1p(max); g.fillRect(30 + i * bw, cv.height - 14 - hh, Math.max(1, bw - 1), hh); });
  g.fillStyle = '#555';
  for (let k = 0; k <= h.counts.length; k += 25) g.fillText(k * h.bin_us + (k === h.counts.length ? '+' : ''), 30 + k * bw - 6, cv.height - 2);
}

// ---- parameter sets ----
function drawParams() {
  const p = M.params;
  const rej = p.rejected ? ` · <span class="bad">version ${p.rejected} rejected</span>` : '';
  $('active').innerHTML = `active version <b>${p.active ?? '–'}</b> (highest seen ${p.last_seen ?? '–'})${rej} · ${esc(p.message || '')}`;
  const set = (p.sets || []).find((s) => s.version === p.active);
  const vec = (v) => v.map((x) => fmt(x, 3)).join(', ');
  rows($('set-channels').tBodies[0], set ? set.channels.map((c) => [esc(c.name), fmt(c.target_hz, 2), vec(c.tu), vec(c.ty), c.b.map((x) => x.toExponential(3)).join(', '), c.a.map((x) => x.toFixed(5)).join(', ')]) : []);
  rows($('history').tBodies[0], (p.sets || []).slice().reverse().map((s) => [s.version, s.channels.map((c) => esc(c.name)).join(', ') || 'open loop', s.activate_at || 'at once', s.version === p.active ? '<b>active</b>' : '']));
}
async function act(op, body) {
  try {
    const r = await fetch('/api/' + op, { method: 'POST', headers: { 'Content-Type': 'application/json', 'X-Modalrt-Token': token() }, body: JSON.stringify(body || {}) });
    const j = await r.json().catch(() => ({}));
    if (!r.ok) { event(`${op} refused: ${j.error || r.status}`, 'bad'); return { ok: false, error: j.error }; }
    event(`${op} sent`); return { ok: true };
  } catch (e) { event(`${op}: ${e}`, 'bad'); return { ok: false, error: String(e) }; }
}
M.act = act;
function bind(id, f) { const e = $(id); if (e) e.onclick = f; }
bind('publish', async () => {
  const f = $('set-file').files[0];
  if (!f) { event('publish: choose a set file first', 'warn'); return; }
  const v = $('set-version').value;
  act('publish', { text: await f.text(), version: v === 'next' ? 'next' : null });
});
bind('params-rollback', () => act('rollback'));
bind('designer-rollback', () => act('rollback'));
bind('identify', () => { const s = Number($('identify-seconds').value); act('identify', s > 0 ? { seconds: s } : {}); });
bind('apply', () => {
  const t = $('apply-targets').value.split(/[ ,]+/).filter(Boolean).map(Number);
  act('apply', { targets: t, ppf: $('apply-ppf').value || 'auto' });
});

// ---- designer ----
function onAction(m) {
  M.action = m;
  if (m.state === 'running') {
    const frac = m.total ? m.done / m.total : 0;
    $('progress-bar').style.width = (100 * frac) + '%';
    const ph = m.progress && (m.progress.phase || m.progress.message);
    $('progress-text').textContent = `${m.op}: ${ph ? (typeof ph === 'string' ? ph : JSON.stringify(ph)) : 'running'} ${m.total ? Math.round(100 * frac) + ' %' : ''}`;
  } else {
    $('progress-bar').style.width = m.state === 'done' ? '100%' : '0';
    $('progress-text').textContent = `${m.op} ${m.state}${m.error ? ': ' + m.error : ''}`;
    event(`${m.op} ${m.state}${m.error ? ': ' + m.error : ''}`, m.state === 'done' ? 'ok' : 'bad');
    if (m.op === 'apply' && m.state === 'done') { M.lastApply = m.result; drawModes(); drawSpectra(); }
  }
}
function drawDesigner() {
  const d = M.designer;
  if (d.error) { $('designer-state').innerHTML = `<span class="bad">${esc(d.error)}</span>`; return; }
  const s = d.status;
  const phase = typeof s.phase === 'string' ? s.phase : JSON.stringify(s.phase);
  $('designer-state').innerHTML = `phase <b>${esc(phase)}</b> · last version ${s.last_version} · loop runs ${s.loop_active_version ?? '–'}<br>last FRD: ${esc(s.last_frd || '–')}`;
  const dbs = (v) => (v || []).map((x) => (x >= 0 ? '+' : '') + x.toFixed(1)).join(', ') || '–';
  rows($('published').tBodies[0], (s.published || []).map((p) => [p.version, dbs(p.predicted_db), dbs(p.measured_db), p.bad ? 'rolled back' : '']));
}
function drawModes() {
  const v = M.lastApply && M.lastApply.verdict;
  rows($('modes').tBodies[0], v ? v.modes.map((m) => [m.mode, fmt(m.freq_hz, 2), fmt(m.open_db), fmt(m.predicted_db), fmt(m.measured_db), m.target ? 'target' : '']) : []);
}

// ---- log ----
function drawLog() {
  const l = M.log;
  if (!l.running) { $('log').innerHTML = '<dt>logger</dt><dd class="warn">not on status</dd>'; return; }
  const bytes = (l.files || []).reduce((a, f) => a + f.bytes, 0);
  $('log').innerHTML = `<dt>file</dt><dd>${esc(l.file || '?')}</dd><dt>directory</dt><dd>${esc(l.dir || '?')} (${(bytes / 1048576).toFixed(1)} MB in ${(l.files || []).length} files)</dd>` +
    `<dt>rows</dt><dd>${l.rows}</dd><dt>gaps so far</dt><dd class="${l.gaps ? 'bad' : 'ok'}">${l.gaps} (${l.gap_samples} samples)</dd>`;
  rows($('log-files').tBodies[0], (l.files || []).map((f) => [esc(f.name), (f.bytes / 1048576).toFixed(2) + ' MB']));
}

function frame() { try { drawStrip(); } catch (e) { console.error(e); } requestAnimationFrame(frame); }
connect();
requestAnimationFrame(frame);
