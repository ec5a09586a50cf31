/* Text2Graph VPR — the browser page.
 *
 * Plain ES2020, no libraries, no build step. The server sends a strict Content-Security-Policy
 * (script-src 'self', style-src 'self', connect-src 'self'), so this file:
 *   - never uses inline handlers, `style="…"` attributes or eval;
 *   - sets dynamic styles only through the CSSOM (`el.style.width = …`), which CSP allows;
 *   - builds DOM with createElement + textContent, never innerHTML with server data;
 *   - talks only to its own origin (map tiles are the one exception, and only when the
 *     server's config names a tile URL, which the server then also allows in img-src).
 */
'use strict';

(() => {
  // ------------------------------------------------------------------ config & state

  /** Used until /ui/config.json answers (and if it cannot be read). */
  const DEFAULT_CONFIG = {
    version: '',
    keys: { read: false, admin: false },
    vlm: false,
    tile_url: null,
    tile_attribution: null,
    max_k: 50,
    default_k: 10,
    max_frames: 16,
    max_query_text_bytes: 8192,
    max_import_bytes: 0,
    alpha_strategies: ['constant', 'threshold', 'logistic'],
    rankings: ['learned', 'fusion', 'paper'],
  };

  /** sessionStorage only: the key must not outlive the tab (no localStorage, no cookies). */
  const KEY_STORAGE = 't2g-vpr.api-key';
  const IMPORT_POLL_MS = 500;
  const TERMINAL = new Set(['succeeded', 'failed', 'cancelled']);

  const state = {
    config: { ...DEFAULT_CONFIG },
    // Each async flow bumps its token; a response whose token is stale is dropped, so a slow
    // answer never overwrites a newer one.
    tokens: { query: 0, explain: 0, browse: 0, place: 0 },
    query: null, // { request, response, items: [{ c, parts, rank }] }
    selected: null, // match_id of the open explanation
    frames: [], // [{ id, kind: 'description'|'image', text, dataUrl, name, objectUrl }]
    frameSeq: 0,
    browse: { stack: [null], next: null, filters: null },
    importJob: null, // { id, timer, status }
  };

  // ------------------------------------------------------------------ DOM helpers

  const $ = (id) => document.getElementById(id);
  const SVG_NS = 'http://www.w3.org/2000/svg';

  /** Sets attributes; `text` sets textContent and `on<event>` adds a listener. */
  function setAttrs(el, attrs) {
    for (const [k, v] of Object.entries(attrs)) {
      if (v === undefined || v === null || v === false) continue;
      if (k === 'text') el.textContent = String(v);
      else if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
      else el.setAttribute(k, v === true ? '' : String(v));
    }
  }

  function appendAll(el, children) {
    for (const c of children.flat(Infinity)) {
      if (c === null || c === undefined || c === false) continue;
      el.append(c instanceof Node ? c : String(c));
    }
  }

  /** An HTML element. */
  function h(tag, attrs = {}, ...children) {
    const el = document.createElement(tag);
    setAttrs(el, attrs);
    appendAll(el, children);
    return el;
  }

  /** An SVG element. */
  function s(tag, attrs = {}, ...children) {
    const el = document.createElementNS(SVG_NS, tag);
    setAttrs(el, attrs);
    appendAll(el, children);
    return el;
  }

  const isNum = (x) => typeof x === 'number' && Number.isFinite(x);
  const fmt = (x, digits = 3) => (isNum(x) ? x.toFixed(digits) : '—');
  const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));
  const partName = (name) => String(name).replace(/_/g, ' ');

  function fmtDistance(m) {
    if (!isNum(m)) return '—';
    if (m >= 10000) return `${Math.round(m / 1000)} km`;
    if (m >= 1000) return `${(m / 1000).toFixed(1)} km`;
    return `${Math.round(m)} m`;
  }

  function fmtDuration(sec) {
    if (!isNum(sec)) return '—';
    if (sec < 1) return 'under a second';
    if (sec < 90) return `${Math.round(sec)} s`;
    if (sec < 5400) return `${Math.round(sec / 60)} min`;
    return `${(sec / 3600).toFixed(1)} h`;
  }

  const fmtLatLon = (loc) => (loc ? `${fmt(loc.lat, 5)}, ${fmt(loc.lon, 5)}` : '—');
  const utf8Bytes = (text) => new TextEncoder().encode(text).length;

  function truncate(text, max) {
    const t = String(text || '');
    return t.length > max ? `${t.slice(0, max - 1)}…` : t;
  }

  /** Writes a message into one of the aria-live status regions. */
  function say(regionId, message, kind = 'info') {
    const el = $(regionId);
    if (!el) return;
    el.textContent = message || '';
    el.dataset.kind = message ? kind : '';
  }

  // ------------------------------------------------------------------ API key

  function getKey() {
    try {
      return sessionStorage.getItem(KEY_STORAGE) || '';
    } catch {
      return '';
    }
  }

  function setKey(key) {
    try {
      if (key) sessionStorage.setItem(KEY_STORAGE, key);
      else sessionStorage.removeItem(KEY_STORAGE);
    } catch {
      /* storage disabled: the key simply is not kept */
    }
  }

  const readNeedsKey = () => Boolean(state.config.keys && state.config.keys.read);
  const anyKeys = () => Boolean(state.config.keys && (state.config.keys.read || state.config.keys.admin));

  // ------------------------------------------------------------------ api()

  class ApiError extends Error {
    constructor(message, status, problem) {
      super(message);
      this.name = 'ApiError';
      this.status = status;
      this.problem = problem;
    }
  }

  /** Turns a non-2xx response (problem JSON, or anything else) into an ApiError. */
  async function problemError(res) {
    let problem = null;
    let text = '';
    try {
      text = await res.text();
      problem = JSON.parse(text);
    } catch {
      /* not JSON: fall back to the text or the status line */
    }
    // Only plain text is worth showing as is; an HTML error page (say, from a proxy) is not.
    const plain = /^text\/plain/i.test(res.headers.get('Content-Type') || '') ? text.trim().slice(0, 300) : '';
    let detail = (problem && (problem.detail || problem.title)) || plain
      || `HTTP ${res.status}${res.statusText ? ` ${res.statusText}` : ''}`;
    const sentence = detail.replace(/[.\s]+$/, '');
    if (res.status === 401) detail = `Not authorised: ${sentence}. Enter a valid API key above and press “Use key”.`;
    else if (res.status === 403) detail = `Forbidden: ${sentence}.`;
    return new ApiError(detail, res.status, problem);
  }

  /**
   * The one way this page calls the API: same origin, the Bearer key when there is one, and
   * errors thrown as ApiError whose message is the problem's `detail`.
   * opts: { method, json, body, headers, as: 'json'|'text'|'blob' }.
   */
  async function api(path, opts = {}) {
    const { method = 'GET', json, body, headers = {}, as = 'json' } = opts;
    const init = { method, headers: { ...headers }, cache: 'no-store', credentials: 'same-origin' };
    const key = getKey();
    if (key) init.headers.Authorization = `Bearer ${key}`;
    if (json !== undefined) {
      init.body = JSON.stringify(json);
      init.headers['Content-Type'] = 'application/json';
    } else if (body !== undefined) {
      init.body = body;
    }
    if (as === 'json' && !init.headers.Accept) init.headers.Accept = 'application/json';
    let res;
    try {
      res = await fetch(path, init);
    } catch (e) {
      throw new ApiError(`The server could not be reached (${e.message}).`, 0, null);
    }
    if (!res.ok) throw await problemError(res);
    if (as === 'blob') return res.blob();
    if (as === 'text') return res.text();
    if (res.status === 204) return null;
    return res.json();
  }

  /** Saves a Blob through a temporary object URL and <a download> (never a plain link, so the
   *  Authorization header is sent with the fetch that produced the blob). */
  function saveBlob(blob, filename) {
    const url = URL.createObjectURL(blob);
    const a = h('a', { href: url, download: filename, class: 'visually-hidden', tabindex: '-1' });
    document.body.append(a);
    a.click();
    a.remove();
    setTimeout(() => URL.revokeObjectURL(url), 10000);
  }

  // ------------------------------------------------------------------ header: config, readiness, key

  async function loadConfig() {
    try {
      const res = await fetch('/ui/config.json', { cache: 'no-store' });
      if (res.ok) state.config = { ...DEFAULT_CONFIG, ...(await res.json()) };
    } catch {
      /* keep the defaults */
    }
  }

  async function refreshServerInfo() {
    const parts = [];
    if (state.config.version) parts.push(`version ${state.config.version}`);
    try {
      const res = await fetch('/readyz', { cache: 'no-store' });
      const r = await res.json();
      parts.push(`${r.places} places stored`);
      parts.push(r.ready ? 'ready' : `not ready${r.detail ? `: ${r.detail}` : ''}`);
    } catch {
      parts.push('readiness unknown');
    }
    $('server-info').textContent = parts.join(' · ');
  }

  function describeKeyState() {
    if (!anyKeys()) {
      say('key-status', 'This server asks for no API key.');
    } else if (getKey()) {
      say('key-status', 'A key is set for this tab (kept in session storage only).');
    } else if (readNeedsKey()) {
      say('key-status', 'This server needs an API key: enter it to search, browse and import.');
    } else {
      say('key-status', 'Reading is open; imports need the admin key.');
    }
  }

  async function useKey(ev) {
    ev.preventDefault();
    const input = $('api-key');
    const key = input.value.trim();
    input.value = '';
    if (!key) {
      say('key-status', 'Type a key first.', 'error');
      input.focus();
      return;
    }
    setKey(key);
    if (!readNeedsKey()) {
      say('key-status', 'Key set for this tab; it is sent as Authorization: Bearer.', 'ok');
      return;
    }
    // Check the key with a cheap read, so a typo shows up now rather than on the first search.
    try {
      await api('/places?limit=1');
      say('key-status', 'Key accepted; it is kept for this tab only.', 'ok');
      if (!state.browse.filters) listPlaces('first');
    } catch (e) {
      if (e.status === 401) setKey('');
      say('key-status', e.message, 'error');
    }
  }

  function forgetKey() {
    setKey('');
    $('api-key').value = '';
    describeKeyState();
  }

  // ------------------------------------------------------------------ Ask: the form

  function fillSelect(select, values, defaultLabel) {
    select.replaceChildren(
      h('option', { value: '', text: defaultLabel }),
      ...values.map((v) => h('option', { value: v, text: v })),
    );
  }

  function applyConfig() {
    const c = state.config;
    const k = $('query-k');
    k.max = String(c.max_k);
    k.value = String(clamp(c.default_k || 10, 1, c.max_k || 50));
    fillSelect($('query-ranking'), c.rankings || [], 'Server default');
    fillSelect($('query-alpha'), c.alpha_strategies || [], 'Server default');
    $('frame-images-wrap').hidden = !c.vlm;
    $('vlm-note').hidden = Boolean(c.vlm);
    updateByteCount();
  }

  const queryMode = () => (document.querySelector('input[name="query-mode"]:checked') || {}).value || 'text';

  function onModeChange() {
    const frames = queryMode() === 'frames';
    $('text-mode').hidden = frames;
    $('frames-mode').hidden = !frames;
    if (frames && state.frames.length === 0) addDescriptionFrame(false);
  }

  function updateByteCount() {
    const max = state.config.max_query_text_bytes;
    const n = utf8Bytes($('query-text').value);
    const el = $('query-bytes');
    el.textContent = max ? `${n} of ${max} bytes.` : '';
    el.dataset.kind = max && n > max ? 'error' : '';
  }

  /** Enter submits, Shift+Enter adds a newline (and IME composition is left alone). */
  function onQueryKeydown(ev) {
    if (ev.key === 'Enter' && !ev.shiftKey && !ev.isComposing && !ev.altKey && !ev.ctrlKey && !ev.metaKey) {
      ev.preventDefault();
      $('query-form').requestSubmit();
    }
  }

  // Frames mode: a list of rows, each a description or (with a VLM) an image.

  function addFrame(frame, focus) {
    const max = state.config.max_frames || 16;
    if (state.frames.length >= max) {
      say('ask-status', `A query takes at most ${max} frames.`, 'error');
      return false;
    }
    state.frames.push({ id: ++state.frameSeq, ...frame });
    renderFrames(focus ? state.frameSeq : null);
    return true;
  }

  function addDescriptionFrame(focus = true) {
    addFrame({ kind: 'description', text: '' }, focus);
  }

  function removeFrame(id) {
    const i = state.frames.findIndex((f) => f.id === id);
    if (i < 0) return;
    const [gone] = state.frames.splice(i, 1);
    if (gone.objectUrl) URL.revokeObjectURL(gone.objectUrl);
    renderFrames(null);
    // Keep focus somewhere sensible after the row (and its button) disappeared.
    const next = state.frames[Math.min(i, state.frames.length - 1)];
    const target = next ? document.querySelector(`[data-frame-id="${next.id}"] input, [data-frame-id="${next.id}"] button`) : $('frame-add');
    (target || $('frame-add')).focus();
  }

  function frameRow(frame, index) {
    const n = index + 1;
    const li = h('li', { class: 'frame-row', 'data-testid': 'frame-row', 'data-frame-id': frame.id });
    if (frame.kind === 'description') {
      const id = `frame-desc-${frame.id}`;
      const input = h('input', {
        type: 'text', id, 'data-testid': 'frame-description', autocomplete: 'off',
        placeholder: 'what this camera view shows',
      });
      input.value = frame.text;
      input.addEventListener('input', () => { frame.text = input.value; });
      li.append(h('label', { for: id, text: `Frame ${n} description` }), input);
    } else {
      li.append(
        h('img', { class: 'thumb', src: frame.objectUrl, alt: `Frame ${n}: ${frame.name}` }),
        h('span', { class: 'frame-name', text: `Frame ${n}: image ${frame.name}` }),
      );
    }
    li.append(h('button', {
      type: 'button', class: 'secondary small', 'data-testid': 'frame-remove',
      'aria-label': `Remove frame ${n}`, text: 'Remove', onclick: () => removeFrame(frame.id),
    }));
    return li;
  }

  function renderFrames(focusId) {
    $('frame-list').replaceChildren(...state.frames.map(frameRow));
    if (focusId) {
      const input = document.querySelector(`[data-frame-id="${focusId}"] input`);
      if (input) input.focus();
    }
  }

  function readAsDataUrl(file) {
    return new Promise((resolve, reject) => {
      const reader = new FileReader();
      reader.onload = () => resolve(reader.result);
      reader.onerror = () => reject(reader.error);
      reader.readAsDataURL(file);
    });
  }

  async function onFrameImages(ev) {
    const input = ev.target;
    for (const file of Array.from(input.files || [])) {
      try {
        const dataUrl = await readAsDataUrl(file);
        const ok = addFrame({ kind: 'image', dataUrl, name: file.name, objectUrl: URL.createObjectURL(file) }, false);
        if (!ok) break;
      } catch (e) {
        say('ask-status', `Could not read ${file.name}: ${e && e.message}`, 'error');
      }
    }
    input.value = '';
  }

  class FieldError extends Error {
    constructor(message, field) {
      super(message);
      this.field = field;
    }
  }

  const fieldValue = (id) => $(id).value.trim();

  /** The optional geo prior: all of lat, lon and radius, or none of them. */
  function readGeo(ids) {
    const raw = ids.slice(0, 3).map(fieldValue);
    if (raw.every((v) => v === '')) return null;
    const missing = raw.findIndex((v) => v === '');
    if (missing >= 0) throw new FieldError('The geographic filter needs latitude, longitude and radius (or none of them).', ids[missing]);
    const [lat, lon, radius] = raw.map(Number);
    if (!(lat >= -90 && lat <= 90)) throw new FieldError('Latitude must be between −90 and 90.', ids[0]);
    if (!(lon >= -180 && lon <= 180)) throw new FieldError('Longitude must be between −180 and 180.', ids[1]);
    if (!(radius > 0)) throw new FieldError('The radius must be a positive number of metres.', ids[2]);
    return { lat, lon, radius_m: radius };
  }

  /** The POST /queries body from the form; optional fields that are empty are left out. */
  function buildQuery() {
    const c = state.config;
    const body = {};
    if (queryMode() === 'text') {
      const text = fieldValue('query-text');
      if (!text) throw new FieldError('Describe the place first: type what was seen.', 'query-text');
      if (c.max_query_text_bytes && utf8Bytes(text) > c.max_query_text_bytes) {
        throw new FieldError(`The description is longer than ${c.max_query_text_bytes} bytes.`, 'query-text');
      }
      body.text = text;
    } else {
      const frames = state.frames
        .map((f) => (f.kind === 'image' ? { image: f.dataUrl } : (f.text.trim() ? { description: f.text.trim() } : null)))
        .filter(Boolean);
      if (!frames.length) {
        const first = document.querySelector('#frame-list input');
        throw new FieldError('Add at least one frame with a description.', first ? first.id : 'frame-add');
      }
      body.frames = frames;
    }
    const kText = fieldValue('query-k');
    if (kText !== '') {
      const k = Number(kText);
      if (!Number.isInteger(k) || k < 1 || k > c.max_k) throw new FieldError(`k must be a whole number from 1 to ${c.max_k}.`, 'query-k');
      body.k = k;
    }
    const minText = fieldValue('query-min-confidence');
    if (minText !== '') {
      const m = Number(minText);
      if (!(m >= 0 && m <= 1)) throw new FieldError('The minimum confidence must be a number from 0 to 1.', 'query-min-confidence');
      body.min_confidence = m;
    }
    if ($('query-ranking').value) body.ranking = $('query-ranking').value;
    if ($('query-alpha').value) body.alpha_strategy = $('query-alpha').value;
    const geo = readGeo(['geo-lat', 'geo-lon', 'geo-radius']);
    if (geo) body.geo = { ...geo, mode: $('geo-mode').value };
    return body;
  }

  async function runQuery(ev) {
    ev.preventDefault();
    let body;
    try {
      body = buildQuery();
    } catch (e) {
      say('ask-status', e.message, 'error');
      if (e.field && $(e.field)) $(e.field).focus();
      return;
    }
    const token = ++state.tokens.query;
    say('ask-status', 'Searching…');
    $('results').setAttribute('aria-busy', 'true');
    try {
      const response = await api('/queries', { method: 'POST', json: body });
      if (token !== state.tokens.query) return;
      renderResults(body, response);
      const n = response.candidates.length;
      say('ask-status', n ? `${n} place${n === 1 ? '' : 's'} found. Choose one to see why it matched.` : 'No place matched this query.', 'ok');
    } catch (e) {
      if (token === state.tokens.query) say('ask-status', e.message, 'error');
    } finally {
      if (token === state.tokens.query) $('results').removeAttribute('aria-busy');
    }
  }

  // ------------------------------------------------------------------ Ask: score parts

  // Fixed colours for the known evidence names, so a part keeps its colour across queries.
  const PART_COLOURS = {
    chars: '#4e79a7', semantic: '#f28e2b', words: '#e15759', neighbours: '#76b7b2',
    views_best: '#59a14f', lexical: '#edc948', structural: '#b07aa1', views: '#ff9da7',
    views_adjacent: '#9c755f', char_views: '#bab0ac', correspondences: '#8cd17d',
    correspondence_similarity: '#b6992d', geo: '#1d3f72', other: '#6b6b6b',
  };
  const EXTRA_COLOURS = ['#499894', '#d37295', '#a0cbe8', '#ffbe7d', '#86bcb6', '#f1ce63'];

  function partColour(name) {
    if (PART_COLOURS[name]) return PART_COLOURS[name];
    let hash = 0;
    for (const ch of String(name)) hash = (hash * 31 + ch.codePointAt(0)) >>> 0;
    return EXTRA_COLOURS[hash % EXTRA_COLOURS.length];
  }

  /**
   * The named parts that add up to a candidate's score: the learned ranking's parts when
   * present, else the first stage's semantic/lexical/structural parts; plus the geographic
   * part when the score includes it, and an "other" remainder if anything is left over (so
   * the parts always add up to `score`).
   */
  function scoreParts(c) {
    let parts;
    if (c.ranking && Array.isArray(c.ranking.parts)) {
      parts = c.ranking.parts.map((p) => ({ name: p.name, value: p.value, weight: p.weight, part: p.part }));
    } else {
      const b = c.breakdown || {};
      parts = [
        { name: 'semantic', value: b.semantic, part: b.semantic_part },
        { name: 'lexical', value: b.lexical, part: b.lexical_part },
        { name: 'structural', value: b.structural, part: b.structural_part },
      ].filter((p) => isNum(p.part));
    }
    const sum = (list) => list.reduce((acc, p) => acc + (isNum(p.part) ? p.part : 0), 0);
    if (c.geo && isNum(c.geo.part) && c.geo.part !== 0 && isNum(c.score) && Math.abs(c.score - sum(parts)) > 1e-9) {
      parts.push({ name: 'geo', value: c.geo.prior, part: c.geo.part });
    }
    if (isNum(c.score)) {
      const rest = c.score - sum(parts);
      if (Math.abs(rest) > 5e-7) parts.push({ name: 'other', part: rest });
    }
    return parts;
  }

  /** One scale for every bar of a result list: [lo, hi] with lo <= 0 (negative parts). */
  function barDomain(items) {
    let lo = 0;
    let hi = 0;
    for (const { parts } of items) {
      let pos = 0;
      let neg = 0;
      for (const p of parts) {
        if (p.part > 0) pos += p.part;
        else if (p.part < 0) neg += p.part;
      }
      hi = Math.max(hi, pos);
      lo = Math.min(lo, neg);
    }
    if (hi - lo <= 0) hi = lo + 1;
    return { lo, hi };
  }

  /** A stacked horizontal bar (HTML spans sized through the CSSOM); decorative, the text
   *  alternative is a visually hidden sentence next to it. */
  function scoreBar(parts, domain) {
    const bar = h('span', { class: 'bar', 'aria-hidden': 'true' });
    const pct = (v) => ((v - domain.lo) / (domain.hi - domain.lo)) * 100;
    if (domain.lo < 0) {
      const zero = h('span', { class: 'bar-zero' });
      zero.style.left = `${pct(0)}%`;
      bar.append(zero);
    }
    let pos = 0;
    let neg = 0;
    for (const p of parts) {
      if (!isNum(p.part) || p.part === 0) continue;
      let from;
      let to;
      if (p.part > 0) {
        from = pos;
        pos += p.part;
        to = pos;
      } else {
        to = neg;
        neg += p.part;
        from = neg;
      }
      const seg = h('span', {
        class: p.part < 0 ? 'seg neg' : 'seg',
        title: `${partName(p.name)} ${fmt(p.part)}`,
        'data-part': p.name,
      });
      seg.style.left = `${pct(from)}%`;
      seg.style.width = `${pct(to) - pct(from)}%`;
      seg.style.backgroundColor = partColour(p.name);
      bar.append(seg);
    }
    return bar;
  }

  const partsText = (parts) => parts
    .filter((p) => isNum(p.part) && p.part !== 0)
    .map((p) => `${partName(p.name)} ${fmt(p.part)}`)
    .join(', ');

  function renderLegend(items) {
    const names = [];
    for (const { parts } of items) {
      for (const p of parts) if (p.part && !names.includes(p.name)) names.push(p.name);
    }
    const legend = $('score-legend');
    legend.replaceChildren(...names.map((name) => {
      const swatch = h('span', { class: 'swatch', 'aria-hidden': 'true' });
      swatch.style.backgroundColor = partColour(name);
      return h('li', { 'data-part': name }, swatch, partName(name));
    }));
    legend.hidden = names.length === 0;
  }

  // ------------------------------------------------------------------ Ask: the result list

  function matchedText(c, max = 3) {
    const list = (c.matched_nodes || []).slice(0, max)
      .map((m) => `${m.query_node} ↔ ${m.place_node} (${fmt(m.similarity, 2)})`);
    return list.length ? list.join('; ') : 'no matched objects';
  }

  function candidateItem(item, domain) {
    const { c, parts, rank } = item;
    const button = h('button', {
      type: 'button',
      class: 'candidate',
      'data-testid': 'candidate',
      'data-place-id': c.place_id,
      'data-match-id': c.match_id,
      'data-rank': rank,
      'data-score': c.score,
      'aria-describedby': 'candidate-hint',
    },
    h('span', { class: 'cand-head' },
      h('span', { class: 'rank', text: `#${rank}` }), ' ',
      h('span', { class: 'cand-key', text: c.key }), ' ',
      h('span', { class: 'cand-trav', text: c.traversal }),
      h('span', { class: 'cand-score' }, 'score ', h('strong', { text: fmt(c.score) })),
      isNum(c.confidence)
        ? h('span', {
          class: 'cand-conf',
          'data-testid': 'candidate-confidence',
          title: 'The calibrated probability that this place is where the query was taken',
          text: ` · ${Math.round(100 * c.confidence)} % likely here`,
        })
        : null),
    scoreBar(parts, domain),
    h('span', { class: 'visually-hidden', text: '. ' }),
    h('span', { class: 'visually-hidden', 'data-testid': 'score-parts-text', text: `Score parts: ${partsText(parts)}.` }),
    h('span', { class: 'cand-matches', 'data-testid': 'candidate-matches' }, h('span', { class: 'visually-hidden', text: 'Matched objects: ' }), matchedText(c)),
    h('span', { class: 'cand-loc' },
      fmtLatLon(c.location),
      c.geo && isNum(c.geo.distance_m) ? ` · ${fmtDistance(c.geo.distance_m)} from the geographic filter's centre` : ''));
    button.addEventListener('click', (ev) => selectCandidate(item, ev.detail === 0));
    button.addEventListener('mouseenter', () => highlightMarker(c.match_id, true));
    button.addEventListener('mouseleave', () => highlightMarker(c.match_id, false));
    button.addEventListener('focus', () => highlightMarker(c.match_id, true));
    button.addEventListener('blur', () => highlightMarker(c.match_id, false));
    return h('li', {}, button);
  }

  /**
   * The answer's calibrated confidence: the probability that the first candidate lies
   * within the server's radius of the truth, and the "not in the map" verdict with its
   * reasons when it is below the minimum.
   */
  function renderConfidence(response) {
    const box = $('results-confidence');
    if (!isNum(response.confidence)) {
      box.hidden = true;
      box.replaceChildren();
      return;
    }
    const pct = `${Math.round(100 * response.confidence)} %`;
    box.hidden = false;
    box.dataset.inMap = String(response.in_map !== false);
    box.dataset.confidence = String(response.confidence);
    box.classList.toggle('not-in-map', response.in_map === false);
    if (response.in_map === false) {
      const why = (response.abstention || []).join('; ');
      box.replaceChildren(
        h('strong', { text: 'Probably not in the map. ' }),
        document.createTextNode(`Confidence ${pct} is below the minimum of ${Math.round(100 * response.min_confidence)} %${why ? `: ${why}` : ''}. The candidates are listed for inspection.`),
      );
    } else {
      box.replaceChildren(
        h('strong', { text: `Confidence ${pct}` }),
        document.createTextNode(' that the first place is where this was seen.'),
      );
    }
  }

  function renderResults(request, response) {
    const items = (response.candidates || []).map((c, i) => ({ c, parts: scoreParts(c), rank: i + 1 }));
    state.query = { request, response, items, focus: null, contexts: new Map() };
    closeExplanation();
    $('results').hidden = false;

    const t = response.timings || {};
    const bits = [
      `${items.length} place${items.length === 1 ? '' : 's'}`,
      response.ranking ? `${response.ranking} ranking` : '',
      isNum(response.scored) ? `${response.scored} scored` : '',
      response.alpha && isNum(response.alpha.alpha) ? `α ${fmt(response.alpha.alpha, 2)} (${response.alpha.strategy})` : '',
      isNum(t.total_ms) ? `${Math.round(t.total_ms)} ms` : '',
    ].filter(Boolean);
    $('results-summary').textContent = bits.join(' · ');
    renderConfidence(response);

    renderLegend(items);
    const domain = barDomain(items);
    const list = $('candidates');
    list.replaceChildren(...items.map((item) => candidateItem(item, domain)));
    if (!items.length) list.append(h('li', { class: 'empty', 'data-testid': 'no-candidates', text: 'No place matched this query.' }));
    renderMap();
  }

  // ------------------------------------------------------------------ Ask: the map

  const MAP_W = 640;
  const MAP_H = 440;
  const MAP_PAD = 34;
  const EARTH_R = 6371008.8;
  const RAD = Math.PI / 180;

  /**
   * A local equirectangular projection in metres around the middle of the candidates'
   * bounding box, scaled so they all fit: x east, y north (SVG y grows down, so it is negated).
   */
  function makeProjection(locations) {
    const lats = locations.map((l) => l.lat);
    const lons = locations.map((l) => l.lon);
    const lat0 = (Math.min(...lats) + Math.max(...lats)) / 2;
    const lon0 = (Math.min(...lons) + Math.max(...lons)) / 2;
    const k = Math.cos(lat0 * RAD);
    const toMetres = (lat, lon) => ({ x: EARTH_R * (lon - lon0) * RAD * k, y: EARTH_R * (lat - lat0) * RAD });
    let halfX = 0;
    let halfY = 0;
    for (const l of locations) {
      const m = toMetres(l.lat, l.lon);
      halfX = Math.max(halfX, Math.abs(m.x));
      halfY = Math.max(halfY, Math.abs(m.y));
    }
    // At least ±150 m, so a single place (or a tight cluster) shows its surroundings.
    halfX = Math.max(halfX, 150);
    halfY = Math.max(halfY, 150);
    const scale = Math.min((MAP_W / 2 - MAP_PAD) / halfX, (MAP_H / 2 - MAP_PAD) / halfY); // units per metre
    const project = (lat, lon) => {
      const m = toMetres(lat, lon);
      return { x: MAP_W / 2 + m.x * scale, y: MAP_H / 2 - m.y * scale };
    };
    const unproject = (x, y) => ({
      lat: lat0 + ((MAP_H / 2 - y) / scale / EARTH_R) / RAD,
      lon: lon0 + ((x - MAP_W / 2) / scale / EARTH_R / k) / RAD,
    });
    // The radius that covers the whole drawing, for fetching the stored places around.
    const viewRadius = Math.hypot(MAP_W / 2, MAP_H / 2) / scale;
    return { lat0, lon0, scale, project, unproject, viewRadius };
  }

  /** The largest 1/2/5 × 10^n metres not longer than `maxMetres`. */
  function niceLength(maxMetres) {
    const p = 10 ** Math.floor(Math.log10(maxMetres));
    for (const f of [5, 2, 1]) if (f * p <= maxMetres) return f * p;
    return p;
  }

  function scaleBar(proj) {
    const metres = niceLength((MAP_W * 0.28) / proj.scale);
    const len = metres * proj.scale;
    const x = 14;
    const y = MAP_H - 16;
    const label = fmtDistance(metres);
    return {
      label,
      node: s('g', { class: 'scale-bar', 'data-testid': 'map-scale', 'data-metres': metres },
        s('rect', { x: x - 6, y: y - 24, width: len + 12, height: 32, class: 'scale-bg' }),
        s('path', { d: `M${x} ${y - 6}V${y}H${x + len}V${y - 6}`, class: 'scale-line' }),
        s('text', { x: x + len / 2, y: y - 10, 'text-anchor': 'middle', class: 'map-text', text: label })),
    };
  }

  function northArrow() {
    const x = MAP_W - 26;
    const y = 18;
    return s('g', { class: 'north', 'data-testid': 'map-north' },
      s('rect', { x: x - 14, y: y - 6, width: 28, height: 44, rx: 4, class: 'scale-bg' }),
      s('path', { d: `M${x} ${y}L${x + 7} ${y + 18}L${x} ${y + 14}L${x - 7} ${y + 18}Z`, class: 'north-arrow' }),
      s('text', { x, y: y + 34, 'text-anchor': 'middle', class: 'map-text', text: 'N' }));
  }

  /** Web-Mercator tile index of a position at zoom z. */
  function tileXY(lat, lon, z) {
    const n = 2 ** z;
    const latR = clamp(lat, -85.0511, 85.0511) * RAD;
    return {
      x: ((lon + 180) / 360) * n,
      y: ((1 - Math.log(Math.tan(latR) + 1 / Math.cos(latR)) / Math.PI) / 2) * n,
    };
  }

  function tileCorner(x, y, z) {
    const n = 2 ** z;
    return { lon: (x / n) * 360 - 180, lat: Math.atan(Math.sinh(Math.PI * (1 - (2 * y) / n))) / RAD };
  }

  /**
   * Slippy-map tiles under the markers, only when the server configured a tile URL. Each tile's
   * corners go through the same projection as the markers, so they line up (the small shape
   * difference between Mercator and the local projection does not matter at these scales).
   */
  function tileLayer(proj, template) {
    const g = s('g', { class: 'tiles' });
    const nw = proj.unproject(0, 0);
    const se = proj.unproject(MAP_W, MAP_H);
    const mPerUnit = 1 / proj.scale;
    let z = clamp(Math.round(Math.log2((2 * Math.PI * EARTH_R * Math.cos(proj.lat0 * RAD)) / (256 * mPerUnit))), 0, 19);
    let a;
    let b;
    for (;;) {
      a = tileXY(nw.lat, nw.lon, z);
      b = tileXY(se.lat, se.lon, z);
      const count = (Math.floor(b.x) - Math.floor(a.x) + 1) * (Math.floor(b.y) - Math.floor(a.y) + 1);
      if (count <= 48 || z === 0) break;
      z -= 1;
    }
    const n = 2 ** z;
    for (let ty = Math.max(0, Math.floor(a.y)); ty <= Math.min(n - 1, Math.floor(b.y)); ty++) {
      for (let tx = Math.floor(a.x); tx <= Math.floor(b.x); tx++) {
        const c1 = tileCorner(tx, ty, z);
        const c2 = tileCorner(tx + 1, ty + 1, z);
        const p1 = proj.project(c1.lat, c1.lon);
        const p2 = proj.project(c2.lat, c2.lon);
        const wrapped = ((tx % n) + n) % n;
        const href = template.replace('{z}', z).replace('{x}', wrapped).replace('{y}', ty);
        g.append(s('image', {
          href, x: p1.x, y: p1.y, width: p2.x - p1.x, height: p2.y - p1.y,
          preserveAspectRatio: 'none', 'data-testid': 'map-tile',
        }));
      }
    }
    return g;
  }

  /** The configured attribution, else the tile server's host name. */
  function tileCredit() {
    const c = state.config;
    if (c.tile_attribution) return c.tile_attribution;
    return new URL(c.tile_url.replace(/[{}]/g, ''), location.href).host;
  }

  /** Tile providers ask for their credit on the map itself: bottom right, on a white band. */
  function tileCreditLabel() {
    const text = truncate(tileCredit(), 60);
    const w = Math.min(MAP_W - 200, textWidth(text, `11px ${FONT_STACK}`) + 10);
    return s('g', { class: 'tile-credit', 'data-testid': 'map-attribution' },
      s('rect', { x: MAP_W - w, y: MAP_H - 18, width: w, height: 18, class: 'scale-bg' }),
      s('text', { x: MAP_W - 5, y: MAP_H - 5, 'text-anchor': 'end', class: 'map-credit', text }));
  }

  function marker(item, proj) {
    const { c, rank } = item;
    const p = proj.project(c.location.lat, c.location.lon);
    const g = s('g', {
      class: 'marker', transform: `translate(${p.x.toFixed(1)} ${p.y.toFixed(1)})`,
      'data-testid': 'map-marker', 'data-match-id': c.match_id, 'data-place-id': c.place_id, 'data-rank': rank,
    },
    s('title', { text: `#${rank} ${c.key} (score ${fmt(c.score)})` }),
    s('circle', { r: 11 }),
    s('text', { y: 4, 'text-anchor': 'middle', text: String(rank) }));
    // Mouse shortcut only; the list is the keyboard path to the same action.
    g.addEventListener('click', () => selectCandidate(item, false));
    return g;
  }

  function highlightMarker(matchId, on) {
    const m = document.querySelector(`#map-wrap .marker[data-match-id="${CSS.escape(matchId)}"]`);
    if (m) m.classList.toggle('active', on);
  }

  /** Great-circle distance in metres. */
  function haversine(a, b) {
    const dLat = (b.lat - a.lat) * RAD;
    const dLon = (b.lon - a.lon) * RAD;
    const x = Math.sin(dLat / 2) ** 2 + Math.cos(a.lat * RAD) * Math.cos(b.lat * RAD) * Math.sin(dLon / 2) ** 2;
    return 2 * EARTH_R * Math.asin(Math.min(1, Math.sqrt(x)));
  }

  /** Candidates this close to the selected one stay in view when the map zooms to it. */
  const FOCUS_RADIUS_M = 3000;

  /** The candidates the map frames: all of them, or the selected one and its neighbours. */
  function mapItems(q) {
    const focus = q.focus && q.items.find((i) => i.c.match_id === q.focus);
    if (!focus) return q.items;
    return q.items.filter((i) => haversine(i.c.location, focus.c.location) <= FOCUS_RADIUS_M);
  }

  function mapCaption(q, proj, around, ctx, tiles) {
    const shown = mapItems(q).length;
    let text = q.focus
      ? `Zoomed to the selected candidate (${shown} of ${q.items.length} candidates in view). `
      : `All ${q.items.length} candidates, numbered by rank. `;
    if (ctx && ctx.error) text += `The stored places around could not be loaded: ${ctx.error}`;
    else if (!ctx || ctx.loading) text += 'Loading the stored places around…';
    else text += `Grey dots: ${around.length} other stored places within ${fmtDistance(proj.viewRadius)} of the map's centre${around.length >= 200 ? ' (the first 200)' : ''}.`;
    if (q.request.geo) text += ' Dashed circle: the geographic filter.';
    if (tiles) text += ` Map tiles: ${tileCredit()}.`;
    return text;
  }

  function renderMap() {
    const wrap = $('map-wrap');
    const q = state.query;
    const allButton = $('map-all');
    if (!q || !q.items.length) {
      wrap.replaceChildren();
      $('map-caption').textContent = '';
      allButton.hidden = true;
      return;
    }
    const proj = makeProjection(mapItems(q).map((i) => i.c.location));
    const viewKey = `${proj.lat0.toFixed(6)},${proj.lon0.toFixed(6)},${Math.ceil(proj.viewRadius)}`;
    const ctx = q.contexts.get(viewKey);
    if (!ctx) loadMapContext(q, proj, viewKey);
    const candidateIds = new Set(q.items.map((i) => i.c.place_id));
    const around = ((ctx && ctx.places) || []).filter((p) => !candidateIds.has(p.id));
    const bar = scaleBar(proj);
    const tiles = state.config.tile_url ? tileLayer(proj, state.config.tile_url) : null;
    const label = `Map of ${q.focus ? 'the selected candidate and its neighbours' : `the ${q.items.length} candidates`}, numbered by rank, and ${around.length} other stored places nearby as grey dots. North is up; the scale bar shows ${bar.label}.`;

    const geo = q.request.geo;
    let geoCircle = null;
    if (geo) {
      const c = proj.project(geo.lat, geo.lon);
      geoCircle = s('g', { class: 'geo-prior' },
        s('circle', { cx: c.x, cy: c.y, r: Math.max(2, geo.radius_m * proj.scale), class: 'geo-circle' }),
        s('path', { d: `M${c.x - 6} ${c.y}H${c.x + 6}M${c.x} ${c.y - 6}V${c.y + 6}`, class: 'geo-centre' }));
    }

    const svg = s('svg', {
      class: 'map', 'data-testid': 'map', role: 'img', 'aria-label': label,
      viewBox: `0 0 ${MAP_W} ${MAP_H}`, width: MAP_W, height: MAP_H,
      'data-centre': `${proj.lat0.toFixed(6)},${proj.lon0.toFixed(6)}`,
      'data-metres-per-unit': (1 / proj.scale).toPrecision(6),
      'data-view': q.focus ? 'focus' : 'all',
    },
    s('rect', { x: 0, y: 0, width: MAP_W, height: MAP_H, class: 'map-bg' }),
    tiles,
    geoCircle,
    s('g', { class: 'context' }, around.map((p) => {
      const pt = proj.project(p.location.lat, p.location.lon);
      return s('circle', { cx: pt.x.toFixed(1), cy: pt.y.toFixed(1), r: 3, class: 'map-dot', 'data-testid': 'map-dot', 'data-place-id': p.id },
        s('title', { text: `${p.key} (${p.traversal})` }));
    })),
    // Reverse rank order, so #1 is drawn last and stays on top where markers overlap.
    s('g', { class: 'markers' }, q.items.slice().reverse().map((item) => marker(item, proj))),
    bar.node,
    northArrow(),
    tiles ? tileCreditLabel() : null);
    wrap.replaceChildren(svg);
    if (state.selected) highlightSelectedMarker(state.selected);
    allButton.hidden = !q.focus;
    $('map-caption').textContent = mapCaption(q, proj, around, ctx, tiles);
  }

  /** Fetches the stored places around one map view (grey dots), then redraws the map. */
  async function loadMapContext(q, proj, viewKey) {
    q.contexts.set(viewKey, { loading: true });
    const radius = Math.ceil(proj.viewRadius);
    const path = `/places?near=${proj.lat0.toFixed(6)},${proj.lon0.toFixed(6)}&radius_m=${radius}&limit=200`;
    let ctx;
    try {
      const page = await api(path);
      ctx = { places: page.places || [] };
    } catch (e) {
      ctx = { places: [], error: e.message };
    }
    q.contexts.set(viewKey, ctx);
    if (state.query === q) renderMap();
  }

  /** Zooms the map to one candidate (null: back to all of them). */
  function focusMap(matchId) {
    const q = state.query;
    if (!q || q.focus === matchId) return;
    q.focus = matchId;
    renderMap();
  }

  function highlightSelectedMarker(matchId) {
    for (const m of document.querySelectorAll('#map-wrap .marker')) {
      m.classList.toggle('selected', m.dataset.matchId === matchId);
    }
  }

  // ------------------------------------------------------------------ the SVG graph renderer

  const NODE_H = 40;
  const MIN_GAP_X = 48;
  const GAP_Y = 14;
  const MARGIN = 14;
  const FONT_STACK = 'system-ui, -apple-system, "Segoe UI", Roboto, "Helvetica Neue", Arial, sans-serif';
  const LABEL_FONT = `600 13px ${FONT_STACK}`;
  const ATTR_FONT = `11px ${FONT_STACK}`;
  const EDGE_FONT = `11px ${FONT_STACK}`;
  let measureCtx = null;

  /** Text width in px, via an off-screen canvas (no layout, no DOM insertion). */
  function textWidth(text, font) {
    if (!measureCtx) measureCtx = document.createElement('canvas').getContext('2d');
    if (!measureCtx) return text.length * 7;
    measureCtx.font = font;
    return measureCtx.measureText(text).width;
  }

  const nodePhrase = (n) => [...(n.attributes || []), n.label || n.id].join(' ');

  function nodeBox(n) {
    const title = truncate(n.label || n.id, 28);
    const sub = truncate((n.attributes || []).join(', '), 34);
    const w = Math.max(textWidth(title, LABEL_FONT), sub ? textWidth(sub, ATTR_FONT) : 0) + 22;
    return { title, sub, w: Math.ceil(clamp(w, 64, 240)), h: NODE_H };
  }

  /** Weakly connected components, each a list of node indices in input order. */
  function components(n, edges) {
    const parent = Array.from({ length: n }, (_, i) => i);
    const find = (i) => {
      while (parent[i] !== i) {
        parent[i] = parent[parent[i]];
        i = parent[i];
      }
      return i;
    };
    for (const e of edges) parent[find(e.s)] = find(e.t);
    const groups = new Map();
    for (let i = 0; i < n; i++) {
      const r = find(i);
      if (!groups.has(r)) groups.set(r, []);
      groups.get(r).push(i);
    }
    return [...groups.values()];
  }

  /**
   * Layers (columns) of one component: longest path from its sources, after DFS has turned
   * the edges that close a cycle around so the rest is acyclic. Deterministic: input order.
   */
  function assignLayers(members, edges, layer) {
    const inSet = new Set(members);
    const out = new Map(members.map((i) => [i, []]));
    const indeg = new Map(members.map((i) => [i, 0]));
    for (const e of edges) {
      if (e.s === e.t || !inSet.has(e.s)) continue;
      out.get(e.s).push(e.t);
      indeg.set(e.t, indeg.get(e.t) + 1);
    }
    const colour = new Map(); // 1 on stack, 2 done
    const dag = new Map(members.map((i) => [i, []]));
    const visit = (root) => {
      const stack = [[root, 0]];
      colour.set(root, 1);
      while (stack.length) {
        const top = stack[stack.length - 1];
        const [v, k] = top;
        const next = out.get(v)[k];
        if (next === undefined) {
          colour.set(v, 2);
          stack.pop();
          continue;
        }
        top[1] += 1;
        const c = colour.get(next);
        if (c === 1) dag.get(next).push(v); // back edge: reversed
        else {
          dag.get(v).push(next);
          if (!c) {
            colour.set(next, 1);
            stack.push([next, 0]);
          }
        }
      }
    };
    for (const i of members) if (indeg.get(i) === 0 && !colour.has(i)) visit(i);
    for (const i of members) if (!colour.has(i)) visit(i);
    // Longest path on the DAG by Kahn's order.
    const din = new Map(members.map((i) => [i, 0]));
    for (const v of members) for (const t of dag.get(v)) din.set(t, din.get(t) + 1);
    const queue = members.filter((i) => din.get(i) === 0);
    for (const i of members) layer[i] = 0;
    while (queue.length) {
      const v = queue.shift();
      for (const t of dag.get(v)) {
        layer[t] = Math.max(layer[t], layer[v] + 1);
        din.set(t, din.get(t) - 1);
        if (din.get(t) === 0) queue.push(t);
      }
    }
  }

  /** Orders each layer by the mean position of its neighbours (a few up/down sweeps). */
  function orderLayers(members, edges, layer) {
    const depth = Math.max(...members.map((i) => layer[i])) + 1;
    const layers = Array.from({ length: depth }, () => []);
    for (const i of members) layers[layer[i]].push(i);
    const inSet = new Set(members);
    const nbrs = new Map(members.map((i) => [i, []]));
    for (const e of edges) {
      if (e.s === e.t || !inSet.has(e.s)) continue;
      nbrs.get(e.s).push(e.t);
      nbrs.get(e.t).push(e.s);
    }
    const pos = new Map();
    const index = () => layers.forEach((l) => l.forEach((v, j) => pos.set(v, j / Math.max(1, l.length - 1))));
    index();
    for (let sweep = 0; sweep < 4; sweep++) {
      const order = sweep % 2 === 0 ? layers.keys() : [...layers.keys()].reverse();
      for (const li of order) {
        const key = new Map(layers[li].map((v) => {
          const ns = nbrs.get(v).filter((u) => layer[u] !== li);
          const bary = ns.length ? ns.reduce((a, u) => a + pos.get(u), 0) / ns.length : pos.get(v);
          return [v, bary];
        }));
        layers[li].sort((a, b) => key.get(a) - key.get(b) || a - b);
        index();
      }
    }
    return layers;
  }

  /**
   * A deterministic layered layout, left to right along the relations: connected components
   * stacked top to bottom, isolated objects in a grid underneath. Returns boxes and size.
   */
  function layoutGraph(nodes, edgesIn) {
    const idx = new Map(nodes.map((n, i) => [n.id, i]));
    const edges = edgesIn
      .map((e) => ({ s: idx.get(e.source), t: idx.get(e.target), e }))
      .filter((e) => e.s !== undefined && e.t !== undefined);
    const boxes = nodes.map(nodeBox);
    // Columns sit far enough apart for the longest relation label to fit between them.
    const labelW = Math.max(0, ...edges.map(({ e }) => textWidth(truncate(e.relation, 24), EDGE_FONT)));
    const gapX = Math.ceil(clamp(labelW + 24, MIN_GAP_X, 150));
    const layer = new Array(nodes.length).fill(0);
    const comps = components(nodes.length, edges);
    const connected = comps.filter((c) => c.length > 1).sort((a, b) => b.length - a.length || a[0] - b[0]);
    const singles = comps.filter((c) => c.length === 1).map((c) => c[0]);

    const laid = connected.map((members) => {
      assignLayers(members, edges, layer);
      return orderLayers(members, edges, layer);
    });
    // Column widths shared by all components, so columns line up.
    const colW = [];
    laid.forEach((layers) => layers.forEach((l, li) => {
      colW[li] = Math.max(colW[li] || 0, ...l.map((v) => boxes[v].w));
    }));
    const colX = [];
    let x = MARGIN;
    colW.forEach((w, li) => {
      colX[li] = x;
      x += w + gapX;
    });
    let width = colW.length ? x - gapX + MARGIN : 0;
    let y = MARGIN;
    const slot = NODE_H + GAP_Y;
    for (const layers of laid) {
      const rows = Math.max(...layers.map((l) => l.length));
      layers.forEach((l, li) => {
        const offset = ((rows - l.length) * slot) / 2; // centre short columns
        l.forEach((v, j) => {
          boxes[v].x = colX[li] + (colW[li] - boxes[v].w) / 2;
          boxes[v].y = y + offset + j * slot;
        });
      });
      y += rows * slot + GAP_Y;
    }
    if (singles.length) {
      const cellW = Math.max(...singles.map((v) => boxes[v].w)) + 16;
      const perRow = Math.max(1, Math.min(singles.length, Math.floor((Math.max(width, 4 * cellW) - 2 * MARGIN + 16) / cellW)));
      singles.forEach((v, i) => {
        boxes[v].x = MARGIN + (i % perRow) * cellW;
        boxes[v].y = y + Math.floor(i / perRow) * slot;
      });
      y += Math.ceil(singles.length / perRow) * slot;
      width = Math.max(width, MARGIN * 2 + perRow * cellW - 16);
    }
    return { boxes, edges, width: Math.max(width, 120), height: Math.max(y + MARGIN - GAP_Y, 60) };
  }

  const edgeKey = (e) => `${e.source}\u0000${e.target}\u0000${e.relation}`;

  /** The path of one edge and the point for its label (cubic Bézier at t = ½). */
  function edgeGeometry(a, b) {
    let p0;
    let p3;
    let c1;
    let c2;
    if (a === b) {
      p0 = { x: a.x + a.w * 0.35, y: a.y };
      p3 = { x: a.x + a.w * 0.65, y: a.y };
      c1 = { x: p0.x - 10, y: a.y - 34 };
      c2 = { x: p3.x + 10, y: a.y - 34 };
    } else if (b.x > a.x + a.w) {
      p0 = { x: a.x + a.w, y: a.y + a.h / 2 };
      p3 = { x: b.x, y: b.y + b.h / 2 };
      const dx = (p3.x - p0.x) / 2;
      c1 = { x: p0.x + dx, y: p0.y };
      c2 = { x: p3.x - dx, y: p3.y };
    } else if (b.x + b.w < a.x) {
      p0 = { x: a.x, y: a.y + a.h / 2 };
      p3 = { x: b.x + b.w, y: b.y + b.h / 2 };
      const dx = (p3.x - p0.x) / 2;
      c1 = { x: p0.x + dx, y: p0.y + 30 };
      c2 = { x: p3.x - dx, y: p3.y + 30 };
    } else {
      // Same column: bow out to the right.
      p0 = { x: a.x + a.w, y: a.y + a.h / 2 };
      p3 = { x: b.x + b.w, y: b.y + b.h / 2 };
      const bow = 28 + Math.abs(p3.y - p0.y) * 0.25;
      c1 = { x: p0.x + bow, y: p0.y };
      c2 = { x: p3.x + bow, y: p3.y };
    }
    const mid = {
      x: (p0.x + 3 * c1.x + 3 * c2.x + p3.x) / 8,
      y: (p0.y + 3 * c1.y + 3 * c2.y + p3.y) / 8,
    };
    const f = (n) => n.toFixed(1);
    return { d: `M${f(p0.x)} ${f(p0.y)}C${f(c1.x)} ${f(c1.y)} ${f(c2.x)} ${f(c2.y)} ${f(p3.x)} ${f(p3.y)}`, mid };
  }

  function arrowMarker(id, cls) {
    return s('marker', {
      id, viewBox: '0 0 10 10', refX: 9, refY: 5, markerWidth: 7, markerHeight: 7,
      orient: 'auto-start-reverse', markerUnits: 'userSpaceOnUse', class: cls,
    }, s('path', { d: 'M0 0L10 5L0 10Z' }));
  }

  /**
   * Draws a scene graph as SVG.
   * opts: { idPrefix (unique in the page), label (accessible name), side ('query'|'place'|…),
   *         matches: Map(nodeId → { partners: [ids], pair, similarity, partnerText }),
   *         matchedEdges: Set(edgeKey), dimUnmatched: bool, testid }.
   */
  function renderGraph(graph, opts) {
    const nodes = (graph && graph.nodes) || [];
    const rawEdges = (graph && graph.edges) || [];
    const matches = opts.matches || new Map();
    const matchedEdges = opts.matchedEdges || new Set();
    const layout = layoutGraph(nodes, rawEdges);
    const arrowId = `${opts.idPrefix}-arrow`;
    const arrowHlId = `${opts.idPrefix}-arrow-hl`;
    const top = 8; // room for self-loops and badges above the first row

    const edgeEls = layout.edges.map(({ s: si, t: ti, e }) => {
      const geo = edgeGeometry(layout.boxes[si], layout.boxes[ti]);
      const matched = matchedEdges.has(edgeKey(e));
      const dim = opts.dimUnmatched && !matched;
      return s('g', {
        class: `edge${matched ? ' matched' : ''}${dim ? ' dim' : ''}`,
        'data-testid': matched ? 'matched-edge' : 'graph-edge',
        'data-source': e.source, 'data-target': e.target, 'data-relation': e.relation,
      },
      s('path', { d: geo.d, 'marker-end': `url(#${matched ? arrowHlId : arrowId})` }),
      e.relation ? s('text', { x: geo.mid.x.toFixed(1), y: (geo.mid.y - 3).toFixed(1), 'text-anchor': 'middle', class: 'edge-label', text: truncate(e.relation, 24) }) : null);
    });

    const nodeEls = nodes.map((n, i) => {
      const b = layout.boxes[i];
      const m = matches.get(n.id);
      const dim = opts.dimUnmatched && !m;
      const phrase = nodePhrase(n);
      const name = m
        ? `${phrase}, matched to ${m.partnerText} (similarity ${fmt(m.similarity, 2)})`
        : `${phrase}${opts.dimUnmatched ? ', not matched' : ''}`;
      const g = s('g', {
        class: `node${m ? ' matched' : ''}${dim ? ' dim' : ''}`,
        transform: `translate(${b.x.toFixed(1)} ${b.y.toFixed(1)})`,
        role: 'img', 'aria-label': name,
        'data-testid': m ? 'matched-node' : 'graph-node',
        'data-node-id': n.id, 'data-side': opts.side || '',
        'data-partner-ids': m ? m.partners.join(' ') : null,
        tabindex: m ? '0' : null,
      },
      s('title', { text: name }),
      s('rect', { width: b.w, height: b.h, rx: 7 }),
      s('text', { x: b.w / 2, y: b.sub ? 17 : 25, 'text-anchor': 'middle', class: 'node-label', text: b.title }),
      b.sub ? s('text', { x: b.w / 2, y: 32, 'text-anchor': 'middle', class: 'node-attrs', text: b.sub }) : null,
      m ? s('g', { class: 'badge', 'aria-hidden': 'true' },
        s('circle', { cx: 0, cy: 0, r: 9 }),
        s('text', { x: 0, y: 3.5, 'text-anchor': 'middle', text: String(m.pair) })) : null);
      return g;
    });

    const width = layout.width + 40; // right margin for same-column bows
    const height = layout.height + top;
    const svg = s('svg', {
      class: 'graph', role: 'group', 'aria-label': opts.label,
      'data-testid': opts.testid || null, 'data-side': opts.side || '',
      viewBox: `0 ${-top} ${width} ${height}`, width, height,
    },
    s('defs', {}, arrowMarker(arrowId, 'arrow'), arrowMarker(arrowHlId, 'arrow matched')),
    s('g', { class: 'edges', 'aria-hidden': 'true' }, edgeEls),
    s('g', { class: 'nodes' }, nodeEls),
    nodes.length ? null : s('text', { x: 20, y: 30, class: 'node-label', text: 'No objects.' }));
    svg.style.minWidth = `${Math.round(width * 0.7)}px`;
    return svg;
  }

  /** A sideways-scrolling, keyboard-scrollable box around a graph. */
  function graphBox(svg, label) {
    return h('div', { class: 'graph-scroll', tabindex: '0', role: 'region', 'aria-label': label }, svg);
  }

  /** The graph as text, for screen readers and for copying: objects and relations. */
  function graphAsText(graph, summaryText) {
    const nodes = (graph && graph.nodes) || [];
    const edges = (graph && graph.edges) || [];
    const byId = new Map(nodes.map((n) => [n.id, nodePhrase(n)]));
    return h('details', { class: 'graph-text' },
      h('summary', { text: summaryText }),
      h('p', { text: `Objects (${nodes.length}): ${nodes.map(nodePhrase).join('; ') || 'none'}.` }),
      h('p', { text: `Relations (${edges.length}): ${edges.map((e) => `${byId.get(e.source) || e.source} ${e.relation} ${byId.get(e.target) || e.target}`).join('; ') || 'none'}.` }));
  }

  /** Hover or focus on a matched node lights up its partner(s) in the other graph. */
  function linkPartners(container) {
    const toggle = (node, on) => {
      const other = node.dataset.side === 'query' ? 'place' : 'query';
      node.classList.toggle('hl', on);
      for (const id of (node.dataset.partnerIds || '').split(' ').filter(Boolean)) {
        const sel = `svg[data-side="${other}"] [data-node-id="${CSS.escape(id)}"]`;
        for (const p of container.querySelectorAll(sel)) p.classList.toggle('partner', on);
      }
    };
    for (const node of container.querySelectorAll('[data-testid="matched-node"]')) {
      node.addEventListener('mouseenter', () => toggle(node, true));
      node.addEventListener('mouseleave', () => toggle(node, false));
      node.addEventListener('focus', () => toggle(node, true));
      node.addEventListener('blur', () => toggle(node, false));
    }
  }

  // ------------------------------------------------------------------ See why: the explanation

  function closeExplanation() {
    state.selected = null;
    state.tokens.explain++;
    $('explanation').hidden = true;
    $('explanation-body').replaceChildren();
    say('explain-status', '');
  }

  async function selectCandidate(item, viaKeyboard) {
    const { c, rank } = item;
    state.selected = c.match_id;
    for (const b of document.querySelectorAll('#candidates .candidate')) {
      if (b.dataset.matchId === c.match_id) b.setAttribute('aria-current', 'true');
      else b.removeAttribute('aria-current');
    }
    focusMap(c.match_id);
    highlightSelectedMarker(c.match_id);
    const token = ++state.tokens.explain;
    const box = $('explanation');
    box.hidden = false;
    box.dataset.matchId = c.match_id;
    box.dataset.state = 'loading';
    $('explanation-heading').textContent = `Why #${rank} ${c.key} matched`;
    $('explanation-body').replaceChildren();
    say('explain-status', 'Loading the explanation…');
    if (viaKeyboard) $('explanation-heading').focus();
    else box.scrollIntoView({ block: 'start' });
    try {
      const ex = await api(`/explain/${encodeURIComponent(c.match_id)}`);
      if (token !== state.tokens.explain) return;
      renderExplanation(ex, item);
      box.dataset.state = 'ready';
      say('explain-status', '');
    } catch (e) {
      if (token !== state.tokens.explain) return;
      box.dataset.state = 'error';
      say('explain-status', e.message, 'error');
    }
  }

  /** Node-id maps of the correspondences, both ways, with a pair number for the badges. */
  function correspondenceMaps(correspondences) {
    const q = new Map();
    const p = new Map();
    correspondences.forEach((m, i) => {
      const pair = i + 1;
      const addTo = (map, id, partner, partnerText) => {
        const cur = map.get(id) || { partners: [], pair, similarity: m.similarity, partnerText };
        cur.partners.push(partner);
        map.set(id, cur);
      };
      addTo(q, m.query_node, m.place_node, m.place_phrase || m.place_label);
      addTo(p, m.place_node, m.query_node, m.query_phrase || m.query_label);
    });
    return { q, p };
  }

  function scoreTable(parts, score) {
    const sum = parts.reduce((a, p) => a + (isNum(p.part) ? p.part : 0), 0);
    const row = (p) => {
      const swatch = h('span', { class: 'swatch', 'aria-hidden': 'true' });
      swatch.style.backgroundColor = partColour(p.name);
      return h('tr', { 'data-testid': 'score-part', 'data-name': p.name, 'data-value': p.part, class: p.part ? '' : 'zero' },
        h('th', { scope: 'row' }, swatch, partName(p.name)),
        h('td', { text: fmt(p.value, 4) }),
        h('td', { text: fmt(p.weight, 4) }),
        h('td', { text: fmt(p.part, 4) }));
    };
    return h('table', { class: 'score-table', 'data-testid': 'score-breakdown', 'data-sum': sum, 'data-score': score },
      h('caption', { text: `Score breakdown: the contributions add up to the score ${fmt(score, 4)}` }),
      h('thead', {}, h('tr', {},
        h('th', { scope: 'col', text: 'Part' }),
        h('th', { scope: 'col', text: 'Evidence' }),
        h('th', { scope: 'col', text: 'Weight' }),
        h('th', { scope: 'col', text: 'Contribution' }))),
      h('tbody', {}, parts.map(row)),
      h('tfoot', {}, h('tr', { 'data-testid': 'score-total', 'data-value': sum },
        h('th', { scope: 'row', colspan: '3', text: 'Sum of the contributions = score' }),
        h('td', {}, h('strong', { text: fmt(sum, 4) })))));
  }

  function correspondenceTable(list) {
    if (!list.length) return h('p', { text: 'No object of the query matched one of the place.' });
    return h('table', { class: 'corr-table', 'data-testid': 'correspondences' },
      h('caption', { text: 'Matched objects' }),
      h('thead', {}, h('tr', {},
        h('th', { scope: 'col', text: 'Pair' }),
        h('th', { scope: 'col', text: 'Query object' }),
        h('th', { scope: 'col', text: 'Place object' }),
        h('th', { scope: 'col', text: 'Similarity' }))),
      h('tbody', {}, list.map((m, i) => h('tr', {},
        h('td', { text: String(i + 1) }),
        h('td', { text: m.query_phrase || m.query_label }),
        h('td', { text: m.place_phrase || m.place_label }),
        h('td', { text: fmt(m.similarity, 2) })))));
  }

  function relationList(ex) {
    const e = ex.explanation;
    const phrase = (graph, id) => {
      const n = ((graph && graph.nodes) || []).find((x) => x.id === id);
      return n ? nodePhrase(n) : id;
    };
    const items = (e.matched_edges || []).map((m) => h('li', {},
      `${phrase(ex.query_graph, m.query_edge.source)} ${m.query_edge.relation} ${phrase(ex.query_graph, m.query_edge.target)}`,
      ' ↔ ',
      `${phrase(ex.place_graph, m.place_edge.source)} ${m.place_edge.relation} ${phrase(ex.place_graph, m.place_edge.target)}`,
      m.inverse ? ' (stated the other way round)' : ''));
    return h('div', { class: 'relations' },
      h('h5', { text: 'Agreeing relations' }),
      items.length ? h('ul', { 'data-testid': 'matched-relations' }, items) : h('p', { text: 'No relation of the query holds at the place.' }));
  }

  function unmatchedList(title, list, testid) {
    return h('div', { class: 'unmatched' },
      h('h5', { text: `${title} (${list.length})` }),
      list.length
        ? h('p', { 'data-testid': testid, text: list.map((n) => n.phrase || n.label).join('; ') })
        : h('p', { text: 'None.' }));
  }

  function downloadButtons(matchId) {
    const base = `/explain/${encodeURIComponent(matchId)}`;
    const file = `explanation-${matchId}`;
    const button = (testid, label, path, name) => h('button', {
      type: 'button', class: 'secondary', 'data-testid': testid, text: label,
      onclick: () => downloadExplanation(path, name, testid),
    });
    return h('div', { class: 'downloads', role: 'group', 'aria-label': 'Download the explanation' },
      button('download-json', 'Download JSON', base, `${file}.json`),
      button('download-dot', 'Download DOT', `${base}?format=dot`, `${file}.dot`),
      button('download-svg', 'Download SVG', `${base}?format=svg`, `${file}.svg`));
  }

  async function downloadExplanation(path, filename) {
    say('explain-status', `Downloading ${filename}…`);
    try {
      const blob = await api(path, { as: 'blob' });
      saveBlob(blob, filename);
      say('explain-status', `Saved ${filename}.`, 'ok');
    } catch (e) {
      // A server without ?format=svg answers 4xx: save this page's own drawing instead.
      if (filename.endsWith('.svg') && [400, 404, 406, 415, 422].includes(e.status)) {
        const local = localExplanationSvg();
        if (local) {
          saveBlob(local, filename);
          say('explain-status', `The server could not draw it (${e.message}); saved this page's drawing as ${filename}.`, 'ok');
          return;
        }
      }
      say('explain-status', e.message, 'error');
    }
  }

  /** Styles of a standalone SVG file (the page's stylesheet does not travel with it). */
  const EXPORT_CSS = `
    text { font-family: system-ui, -apple-system, "Segoe UI", Roboto, Arial, sans-serif; }
    .title { font: 700 15px sans-serif; fill: #1b1b1b; }
    .node rect { fill: #fff; stroke: #6b6b6b; stroke-width: 1.2; }
    .node-label { font-weight: 600; font-size: 13px; fill: #1b1b1b; }
    .node-attrs { font-size: 11px; fill: #474747; }
    .node.matched rect { fill: #fff1dc; stroke: #a04e00; stroke-width: 2.5; }
    .node.dim rect { fill: #f7f7f7; stroke: #d0d0d0; stroke-dasharray: 3 2; }
    .node.dim .node-label { fill: #575757; font-weight: 500; }
    .node.dim .node-attrs { fill: #5e5e5e; }
    .badge circle { fill: #a04e00; stroke: #fff; stroke-width: 1.5; }
    .badge text { fill: #fff; font-weight: 700; font-size: 10px; }
    .edge path { fill: none; stroke: #6b6b6b; stroke-width: 1.4; }
    .edge.dim path { stroke: #b9b9b9; }
    .edge.matched path { stroke: #a04e00; stroke-width: 3.2; }
    .edge-label { font-size: 11px; fill: #3d3d3d; stroke: #fff; stroke-width: 3.5px; paint-order: stroke; }
    .edge.matched .edge-label { fill: #a04e00; font-weight: 700; }
    .arrow path { fill: #6b6b6b; }
    .arrow.matched path { fill: #a04e00; }`;

  /** The query and place graphs as drawn here, side by side in one SVG file. */
  function localExplanationSvg() {
    const drawn = ['query-graph', 'place-graph'].map((id) => document.querySelector(`#explanation [data-testid="${id}"]`));
    if (drawn.some((g) => !g)) return null;
    const gap = 32;
    const head = 28;
    const sizes = drawn.map((g) => ({ w: Number(g.getAttribute('width')), h: Number(g.getAttribute('height')) }));
    const width = sizes[0].w + gap + sizes[1].w;
    const height = head + Math.max(sizes[0].h, sizes[1].h);
    const out = s('svg', { xmlns: SVG_NS, width, height, viewBox: `0 0 ${width} ${height}` },
      s('style', { text: EXPORT_CSS }),
      s('rect', { width, height, fill: '#ffffff' }),
      s('text', { x: 4, y: 18, class: 'title', text: 'Query graph' }),
      s('text', { x: sizes[0].w + gap + 4, y: 18, class: 'title', text: 'Place graph' }));
    let x = 0;
    drawn.forEach((g, i) => {
      const copy = g.cloneNode(true);
      copy.removeAttribute('style');
      copy.setAttribute('x', String(x));
      copy.setAttribute('y', String(head));
      out.append(copy);
      x += sizes[i].w + gap;
    });
    const text = `<?xml version="1.0" encoding="UTF-8"?>\n${new XMLSerializer().serializeToString(out)}\n`;
    return new Blob([text], { type: 'image/svg+xml' });
  }

  function renderExplanation(ex, item) {
    const e = ex.explanation || {};
    const corr = e.correspondences || [];
    const maps = correspondenceMaps(corr);
    const qEdges = new Set((e.matched_edges || []).map((m) => edgeKey(m.query_edge)));
    const pEdges = new Set((e.matched_edges || []).map((m) => edgeKey(m.place_edge)));
    const qn = ((ex.query_graph || {}).nodes || []).length;
    const pn = ((ex.place_graph || {}).nodes || []).length;

    const graphs = h('div', { class: 'graphs' },
      h('figure', { class: 'graph-fig' },
        h('figcaption', {}, h('h4', { text: 'Query graph' })),
        graphBox(renderGraph(ex.query_graph, {
          idPrefix: 'gq', side: 'query', testid: 'query-graph', matches: maps.q, matchedEdges: qEdges, dimUnmatched: true,
          label: `Query graph: ${qn} objects, ${corr.length} matched (highlighted and numbered), unmatched dimmed.`,
        }), 'Query graph drawing'),
        graphAsText(ex.query_graph, 'Query graph as text')),
      h('figure', { class: 'graph-fig' },
        h('figcaption', {}, h('h4', { text: `Place graph (${ex.place ? ex.place.key : 'place'})` })),
        graphBox(renderGraph(ex.place_graph, {
          idPrefix: 'gp', side: 'place', testid: 'place-graph', matches: maps.p, matchedEdges: pEdges, dimUnmatched: true,
          label: `Place graph: ${pn} objects, ${corr.length} matched (highlighted and numbered), unmatched dimmed.`,
        }), 'Place graph drawing'),
        graphAsText(ex.place_graph, 'Place graph as text')));

    // The same parts as the candidate's bar, so the table adds up to the listed score.
    const scored = {
      ranking: ex.ranking || item.c.ranking,
      breakdown: e.score || item.c.breakdown,
      geo: item.c.geo,
      score: item.c.score,
    };
    const parts = scoreParts(scored);
    const alpha = ex.alpha || {};

    const body = $('explanation-body');
    body.replaceChildren(
      h('p', { class: 'summary', 'data-testid': 'explanation-summary', text: e.summary || '' }),
      answerConfidence(ex.answer),
      alpha.reason ? h('p', { class: 'hint', text: `Alpha: ${alpha.reason}` }) : null,
      downloadButtons(ex.match_id || item.c.match_id),
      h('p', { class: 'hint', text: 'Matched objects carry the same number in both graphs; focus or hover one to light up its partner. Agreeing relations are drawn thick and orange; objects without a match are dimmed.' }),
      graphs,
      h('div', { class: 'explain-tables' },
        h('div', {}, h('h4', { text: 'Score' }), scoreTable(parts, item.c.score)),
        h('div', {},
          h('h4', { text: 'Correspondences' }),
          correspondenceTable(corr),
          relationList(ex),
          unmatchedList('Unmatched query objects', e.unmatched_query_nodes || [], 'unmatched-query'),
          unmatchedList('Unmatched place objects', e.unmatched_place_nodes || [], 'unmatched-place'))));
    linkPartners(graphs);
  }

  /**
   * The confidence of the answer an explained match came from (absent without a
   * confidence model): the probability that the answer's *first* candidate is right.
   */
  function answerConfidence(answer) {
    if (!answer || !isNum(answer.confidence)) return null;
    const pct = `${Math.round(100 * answer.confidence)} %`;
    const text = answer.in_map
      ? `The answer's confidence that its first candidate is right: ${pct}.`
      : `The answer's confidence was ${pct}, below the minimum of ${Math.round(100 * answer.min_confidence)} %: likely not in the map${(answer.abstention || []).length ? ` (${answer.abstention.join('; ')})` : ''}.`;
    return h('p', {
      class: answer.in_map ? 'confidence' : 'confidence not-in-map',
      'data-testid': 'explanation-confidence',
      'data-confidence': String(answer.confidence),
      'data-in-map': String(Boolean(answer.in_map)),
      text,
    });
  }

  // ------------------------------------------------------------------ Browse

  function readBrowseFilters() {
    const f = { limit: Number($('browse-limit').value) || 50 };
    const traversal = fieldValue('browse-traversal');
    if (traversal) f.traversal = traversal;
    const geo = readGeo(['browse-lat', 'browse-lon', 'browse-radius']);
    if (geo) {
      f.near = `${geo.lat},${geo.lon}`;
      f.radius_m = geo.radius_m;
    }
    return f;
  }

  function placesPath(filters, cursor) {
    const q = new URLSearchParams();
    for (const [k, v] of Object.entries(filters)) q.set(k, String(v));
    if (cursor !== null && cursor !== undefined) q.set('cursor', String(cursor));
    return `/places?${q}`;
  }

  /** where: 'first' (new filters), 'next', 'prev' or 'same'. */
  async function listPlaces(where) {
    const b = state.browse;
    if (where === 'first' || !b.filters) {
      try {
        b.filters = readBrowseFilters();
      } catch (e) {
        say('browse-status', e.message, 'error');
        if (e.field) $(e.field).focus();
        return;
      }
      b.stack = [null];
    } else if (where === 'next') {
      if (b.next === null || b.next === undefined) return;
      b.stack.push(b.next);
    } else if (where === 'prev') {
      if (b.stack.length > 1) b.stack.pop();
    }
    const cursor = b.stack[b.stack.length - 1];
    const token = ++state.tokens.browse;
    say('browse-status', 'Loading places…');
    try {
      const page = await api(placesPath(b.filters, cursor));
      if (token !== state.tokens.browse) return;
      b.next = page.next_cursor;
      renderPlaces(page.places || []);
      const n = (page.places || []).length;
      say('browse-status', n ? `Page ${b.stack.length}: ${n} place${n === 1 ? '' : 's'}.` : 'No stored place matches these filters.', 'ok');
    } catch (e) {
      if (token === state.tokens.browse) say('browse-status', e.message, 'error');
    }
  }

  function renderPlaces(places) {
    const b = state.browse;
    $('browse-results').hidden = false;
    const body = $('places-body');
    body.replaceChildren(...places.map((p) => {
      const tr = h('tr', { 'data-testid': 'place-row', 'data-place-id': p.id },
        h('td', {}, h('button', { type: 'button', class: 'link-button', 'data-testid': 'place-open', text: p.key })),
        h('td', { text: p.traversal }),
        h('td', { text: fmtLatLon(p.location) }),
        h('td', { text: String(p.nodes) }),
        h('td', { text: String(p.edges) }));
      // The whole row is a mouse target; its button is the keyboard one.
      tr.addEventListener('click', (ev) => openPlace(p.id, ev.detail === 0));
      return tr;
    }));
    if (!places.length) body.append(h('tr', {}, h('td', { colspan: '5', text: 'No places.' })));
    $('browse-prev').disabled = b.stack.length <= 1;
    $('browse-next').disabled = b.next === null || b.next === undefined;
    $('browse-page').textContent = `Page ${b.stack.length}`;
  }

  function frameItem(f) {
    const kind = f.kind === 'image' ? 'image' : f.kind;
    const meta = [kind, f.parser ? `parsed by ${f.parser}` : '', f.captioner ? `captioned by ${f.captioner}` : ''].filter(Boolean).join(', ');
    return h('li', { 'data-testid': 'place-frame' },
      h('span', { class: 'hint', text: `Frame ${f.index + 1} (${meta})` }),
      h('p', { text: f.description || (f.image_sha256 ? `image ${f.image_sha256.slice(0, 12)}…` : 'no description') }));
  }

  async function openPlace(id, viaKeyboard) {
    const token = ++state.tokens.place;
    const box = $('place-detail');
    box.hidden = false;
    box.dataset.placeId = id;
    box.dataset.state = 'loading';
    for (const tr of document.querySelectorAll('#places-body tr')) {
      if (String(tr.dataset.placeId) === String(id)) tr.setAttribute('aria-current', 'true');
      else tr.removeAttribute('aria-current');
    }
    $('place-heading').textContent = 'Loading the place…';
    $('place-body').replaceChildren();
    try {
      const p = await api(`/places/${encodeURIComponent(id)}`);
      if (token !== state.tokens.place) return;
      renderPlace(p);
      box.dataset.state = 'ready';
      say('browse-status', '');
    } catch (e) {
      if (token !== state.tokens.place) return;
      box.dataset.state = 'error';
      $('place-heading').textContent = 'Place';
      say('browse-status', e.message, 'error');
    }
    if (viaKeyboard) $('place-heading').focus();
    else box.scrollIntoView({ block: 'start' });
  }

  function renderPlace(p) {
    $('place-heading').textContent = `Place ${p.key} (${p.traversal})`;
    const st = p.stats || {};
    const g = p.graph || { nodes: [], edges: [] };
    const facts = [
      `Location ${fmtLatLon(p.location)}`,
      `${g.nodes.length} objects, ${g.edges.length} relations`,
      isNum(st.connected_components) ? `${st.connected_components} connected groups` : '',
      p.updated_at ? `updated ${new Date(p.updated_at).toISOString().slice(0, 19).replace('T', ' ')} UTC` : '',
    ].filter(Boolean);
    $('place-body').replaceChildren(
      h('p', { class: 'hint', text: facts.join(' · ') }),
      graphBox(renderGraph(g, {
        idPrefix: 'gb', side: 'browse', testid: 'browse-graph',
        label: `Scene graph of ${p.key}: ${g.nodes.length} objects and ${g.edges.length} relations.`,
      }), 'Scene graph drawing'),
      graphAsText(g, 'Scene graph as text'),
      h('h4', { text: `Frames (${(p.frames || []).length})` }),
      h('ol', { class: 'place-frames', 'data-testid': 'place-frames' }, (p.frames || []).map(frameItem)));
  }

  // ------------------------------------------------------------------ Import

  function setImportView(st) {
    const box = $('import-progress');
    box.hidden = false;
    box.dataset.status = st.status;
    if (st.job_id) box.dataset.jobId = st.job_id;
    const bar = $('import-bar');
    const processed = (st.done || 0) + (st.failed || 0);
    if (isNum(st.total) && st.total > 0) {
      bar.max = st.total;
      bar.value = Math.min(processed, st.total);
    } else if (TERMINAL.has(st.status)) {
      bar.max = 1;
      bar.value = 1;
    } else {
      bar.removeAttribute('value'); // indeterminate while the size is unknown
    }
    const total = isNum(st.total) ? st.total : '?';
    $('import-counts').textContent = st.status === 'uploading'
      ? `Uploading ${st.name} (${fmtBytes(st.size)})…`
      : `Status ${st.status}: ${st.done || 0} / ${total} places imported, ${st.failed || 0} failed.`;
    const rate = [];
    if (isNum(st.rate)) rate.push(`${st.rate.toFixed(1)} places/s`);
    if (isNum(st.eta_s) && !TERMINAL.has(st.status)) rate.push(`about ${fmtDuration(st.eta_s)} left`);
    $('import-rate').textContent = rate.join(' · ');
    const errors = $('import-errors');
    const list = st.errors || [];
    errors.replaceChildren(...list.map((e) => {
      // The server's messages usually name the line already ("line 3: …").
      const message = String(e.message || '');
      const text = message.startsWith(`line ${e.line}`) ? message : `line ${e.line}: ${message}`;
      return h('li', { 'data-testid': 'import-error', 'data-line': e.line, text });
    }));
    if (st.errors_truncated) errors.append(h('li', { text: 'More errors were not listed.' }));
    errors.hidden = errors.children.length === 0;
  }

  function fmtBytes(n) {
    if (!isNum(n)) return '';
    if (n >= 1 << 20) return `${(n / (1 << 20)).toFixed(1)} MiB`;
    if (n >= 1024) return `${(n / 1024).toFixed(1)} KiB`;
    return `${n} bytes`;
  }

  function importFinished(st) {
    $('import-cancel').disabled = true;
    if (st.status === 'succeeded') {
      const failed = st.failed ? `, ${st.failed} line${st.failed === 1 ? '' : 's'} failed` : '';
      say('import-status', `Import finished: ${st.done} place${st.done === 1 ? '' : 's'} imported${failed}.`, 'ok');
      refreshServerInfo();
      // The browse list shows what was just imported.
      listPlaces('first');
    } else if (st.status === 'cancelled') {
      say('import-status', `Import cancelled after ${st.done} places.`, 'info');
    } else {
      say('import-status', `Import failed${st.error ? `: ${st.error}` : '.'}`, 'error');
    }
  }

  function pollImport(delay) {
    const job = state.importJob;
    if (!job) return;
    clearTimeout(job.timer);
    job.timer = setTimeout(async () => {
      if (state.importJob !== job) return;
      try {
        const st = await api(`/imports/${encodeURIComponent(job.id)}`);
        if (state.importJob !== job) return;
        job.status = st.status;
        job.failures = 0;
        setImportView(st);
        if (TERMINAL.has(st.status)) importFinished(st);
        else pollImport(IMPORT_POLL_MS);
      } catch (e) {
        if (state.importJob !== job) return;
        // A blip (restart, timeout) should not end the follow-up at once; a few in a row do.
        job.failures = (job.failures || 0) + 1;
        say('import-status', e.message, 'error');
        if (job.failures < 5 && e.status !== 404 && e.status !== 401 && e.status !== 403) pollImport(IMPORT_POLL_MS * 2);
      }
    }, delay);
  }

  async function startImport(ev) {
    ev.preventDefault();
    const input = $('import-file');
    const file = input.files && input.files[0];
    if (!file) {
      say('import-status', 'Choose a .jsonl or .ndjson file first.', 'error');
      input.focus();
      return;
    }
    const max = state.config.max_import_bytes;
    if (max && file.size > max) {
      say('import-status', `The file is ${fmtBytes(file.size)}; this server takes at most ${fmtBytes(max)} per import.`, 'error');
      return;
    }
    if (state.importJob && !TERMINAL.has(state.importJob.status)) {
      say('import-status', 'An import is still running: wait for it or cancel it first.', 'error');
      return;
    }
    state.importJob = null;
    say('import-status', 'Uploading…');
    setImportView({ status: 'uploading', name: file.name, size: file.size });
    try {
      const acc = await api('/imports', { method: 'POST', body: file, headers: { 'Content-Type': 'application/x-ndjson' } });
      state.importJob = { id: acc.job_id, status: acc.status, timer: null };
      setImportView({ ...acc, done: 0, failed: 0, errors: [] });
      say('import-status', `Import ${acc.job_id} accepted: ${acc.total} lines.`);
      $('import-cancel').disabled = false;
      pollImport(0);
    } catch (e) {
      setImportView({ status: 'error', done: 0, failed: 0, total: null, errors: [] });
      $('import-counts').textContent = 'The upload was refused.';
      say('import-status', e.message, 'error');
    }
  }

  async function cancelImport() {
    const job = state.importJob;
    if (!job) return;
    try {
      const st = await api(`/imports/${encodeURIComponent(job.id)}`, { method: 'DELETE' });
      say('import-status', 'Cancelling…');
      if (st && st.status) {
        job.status = st.status;
        setImportView(st);
        if (TERMINAL.has(st.status)) {
          clearTimeout(job.timer);
          importFinished(st);
        }
      }
    } catch (e) {
      say('import-status', e.message, 'error');
    }
  }

  // ------------------------------------------------------------------ start-up

  function wire() {
    $('key-form').addEventListener('submit', useKey);
    $('api-key-clear').addEventListener('click', forgetKey);
    $('query-form').addEventListener('submit', runQuery);
    $('query-text').addEventListener('keydown', onQueryKeydown);
    $('query-text').addEventListener('input', updateByteCount);
    for (const r of document.querySelectorAll('input[name="query-mode"]')) r.addEventListener('change', onModeChange);
    $('frame-add').addEventListener('click', () => addDescriptionFrame(true));
    $('frame-images').addEventListener('change', onFrameImages);
    $('browse-form').addEventListener('submit', (ev) => {
      ev.preventDefault();
      listPlaces('first');
    });
    $('browse-next').addEventListener('click', () => listPlaces('next'));
    $('browse-prev').addEventListener('click', () => listPlaces('prev'));
    $('import-form').addEventListener('submit', startImport);
    $('import-cancel').addEventListener('click', cancelImport);
    $('map-all').addEventListener('click', () => focusMap(null));
  }

  async function init() {
    wire();
    await loadConfig();
    applyConfig();
    onModeChange();
    describeKeyState();
    refreshServerInfo();
    // Without a key a keyed server would answer 401; wait for the key instead.
    if (!readNeedsKey() || getKey()) listPlaces('first');
    document.documentElement.dataset.ready = 'true';
    // scripts/ui-timing.sh reads this mark: navigation start to a usable page.
    performance.mark('t2g:ready');
  }

  init();
})();
