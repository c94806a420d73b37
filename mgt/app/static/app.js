// mgt app: the page's code (plain JS module, no build step). Talks to the JSON API of mgt/app/server.py:
// upload -> poll the job's state (stages, progress) -> show the result (3D viewer, overlay, people, warnings,
// downloads). three.js is loaded from /three/ (the local npm install) only when a result is shown.
const $ = (id) => document.getElementById(id);
const api = (path) => `/api${path}`;
const POLL_MS = 400;
const LABELS = {
  glb: 'GLB', obj: 'OBJ', ply: 'PLY', json: 'JSON report', avatar: 'avatar GLB (rigged, textured)',
  avatar_rest: 'avatar GLB, rest pose', body: 'body.json', keypoints: 'keypoints.json',
  sequence: 'sequence GLB', vertices: 'vertices.npz', overlay_video: 'overlay MP4', report: 'report JSON',
};
const DOWNLOADS = ['glb', 'obj', 'ply', 'json', 'avatar', 'avatar_rest', 'body', 'keypoints', 'sequence', 'vertices',
  'overlay_video', 'report'];

let current = null;    // the job id on screen
let pollTimer = null;
let health = null;

function el(tag, attrs = {}, text = null) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== null) e.textContent = text;
  return e;
}

function showError(message) {
  const box = $('error');
  box.textContent = message;
  box.hidden = !message;
}

async function readJson(resp) {
  try { return await resp.json(); } catch (e) { return { error: `the server answered ${resp.status}` }; }
}

// ------------------------------------------------------------------------------------------ health
async function checkHealth() {
  try {
    const r = await fetch(api('/health'));
    health = await r.json();
    const w = health.worker;
    const text = w.state === 'ready' ? `model loaded (${w.load_s} s); ${w.queued} waiting, ${w.capacity} at most`
      : w.state === 'starting' ? 'loading the model... (uploads wait for it)'
      : `worker: ${w.state}${w.error ? ': ' + w.error : ''}`;
    $('health').textContent = text;
    $('health').dataset.state = w.state;
  } catch (e) {
    $('health').textContent = 'the server does not answer';
  }
}

// ------------------------------------------------------------------------------------------ upload
function options() {
  const form = new FormData();
  const person = $('opt-person').value.trim();
  if (person !== '') form.append('person', person);
  const ph = $('opt-phenotype').value.trim();
  if (ph) form.append('phenotype', ph);
  if ($('opt-refine').checked) form.append('refine', '1');
  if ($('opt-rest').checked) form.append('rest_pose', '1');
  return form;
}

async function upload(file) {
  showError('');
  const form = options();
  form.append('file', file, file.name);
  $('job').hidden = false;
  $('result').hidden = true;
  $('job-title').textContent = `${file.name}: uploading...`;
  $('progress').value = 0;
  $('stages').replaceChildren();
  let resp;
  try {
    resp = await fetch(api('/jobs'), { method: 'POST', body: form });
  } catch (e) {
    showError(`upload failed: ${e}`);
    $('job').hidden = true;
    return;
  }
  const data = await readJson(resp);
  if (resp.status !== 202) {
    $('job').hidden = true;
    showError(data.status === 'busy' ? `The server is busy: ${data.error}` : data.error || `refused (${resp.status})`);
    return;
  }
  track(data.id);
}

async function choosePerson(jobId, index) {
  showError('');
  const form = new FormData();
  form.append('person', String(index));
  const resp = await fetch(api(`/jobs/${jobId}/person`), { method: 'POST', body: form });
  const data = await readJson(resp);
  if (resp.status !== 202) { showError(data.error || `refused (${resp.status})`); return; }
  track(data.id);
}

// ------------------------------------------------------------------------------------------ progress
function track(id) {
  current = id;
  history.replaceState(null, '', `#job=${id}`);
  clearTimeout(pollTimer);
  poll(id);
}

async function poll(id) {
  if (id !== current) return;
  let state;
  try {
    const r = await fetch(api(`/jobs/${id}`));
    if (r.status === 404) { showError('no such job (removed?)'); $('job').hidden = true; return; }
    state = await r.json();
  } catch (e) {
    pollTimer = setTimeout(() => poll(id), 2 * POLL_MS);
    return;
  }
  renderProgress(state);
  if (state.state === 'done') {
    showResult(state);
    refreshJobs();
  } else if (state.state === 'failed') {
    showError(state.error || 'the job failed');
    $('result').hidden = true;
    refreshJobs();
  } else {
    pollTimer = setTimeout(() => poll(id), POLL_MS);
  }
}

function renderProgress(state) {
  $('job').hidden = false;
  $('job').dataset.state = state.state;
  $('job').dataset.id = state.id;
  const person = state.options && state.options.person_index != null ? `, person ${state.options.person_index}` : '';
  $('job-title').textContent = `${state.name} (${state.kind}${person})`;
  $('progress').value = state.state === 'done' ? 1 : state.progress || 0;
  const list = $('stages');
  list.replaceChildren();
  for (const [name, s] of Object.entries(state.stages || {})) {
    const seconds = s.seconds != null ? ` ${s.seconds.toFixed(1)} s` : '';
    const li = el('li', { class: s.state, 'data-stage': name }, name + seconds);
    list.append(li);
  }
  const words = {
    queued: state.ahead ? `waiting: ${state.ahead} job(s) ahead` : 'waiting for the worker',
    running: `running: ${state.stage || ''}`, done: `done in ${state.result ? state.result.seconds.toFixed(1) : '?'} s`,
    failed: 'failed',
  };
  $('job-state').textContent = words[state.state] || state.state;
}

// ------------------------------------------------------------------------------------------ result
function fileUrl(id, key, download = false) {
  return api(`/jobs/${id}/files/${key}`) + (download ? '?download=1' : '');
}

function showResult(state) {
  const r = state.result, id = state.id;
  $('result').hidden = false;
  $('result').dataset.id = id;
  const verdict = $('verdict');
  verdict.className = r.verdict || '';
  verdict.textContent = r.verdict ? `Result: ${r.verdict.toUpperCase()}` : `${r.frames} frames`;
  const warnings = $('warnings');
  warnings.replaceChildren();
  const notes = [...(r.warnings || [])];
  if (r.unseen && r.unseen.length) notes.push(`not seen in the image: ${r.unseen.join(', ')}`);
  if (r.fit && r.fit.accepted === false) notes.push(`fit to the photo not applied: ${r.fit.reason}`);
  for (const w of notes) warnings.append(el('li', {}, w));

  const dl = $('downloads');
  dl.replaceChildren();
  for (const key of DOWNLOADS) {
    if (!(r.files || []).includes(key)) continue;
    dl.append(el('a', { href: fileUrl(id, key, true), 'data-kind': key, download: '' }, LABELS[key] || key));
  }
  const people = $('people');
  people.replaceChildren();
  const hasPeople = (r.files || []).includes('people');
  $('people-box').hidden = !hasPeople;
  if (hasPeople) {
    $('people-img').src = fileUrl(id, 'people');
    for (const p of r.people || []) {
      const b = el('button', { type: 'button', 'data-person': String(p.index) },
        `person ${p.index}${p.index === 0 ? ' (surest)' : ''}`);
      if (p.index === r.person_index) b.classList.add('chosen');
      b.title = `detector score ${p.score}`;
      b.addEventListener('click', () => {
        if (p.index !== r.person_index) choosePerson(id, p.index);
      });
      people.append(b);
    }
  }
  const overlay = $('overlay');
  overlay.hidden = !(r.files || []).includes('overlay');
  if (!overlay.hidden) overlay.src = fileUrl(id, 'overlay');
  const key = r.viewer === 'avatar' ? 'avatar' : r.viewer === 'sequence' ? 'sequence' : 'glb';
  $('viewer-kind').textContent = key === 'avatar' ? '(textured, rigged avatar)' : key === 'sequence' ?
    '(the video, frame by frame)' : '(vertex colours)';
  showModel(fileUrl(id, key), id);
}

// ------------------------------------------------------------------------------------------ the 3D viewer
let viewer = null;  // {THREE, renderer, scene, camera, controls, root, mixer}
window.mgtViewer = { loaded: null, error: null, meshes: 0, vertices: 0 };

async function makeViewer() {
  const THREE = await import('three');
  const { OrbitControls } = await import('three/addons/controls/OrbitControls.js');
  const { GLTFLoader } = await import('three/addons/loaders/GLTFLoader.js');
  const box = $('viewer');
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(box.clientWidth, box.clientHeight);
  renderer.outputColorSpace = THREE.SRGBColorSpace;
  box.replaceChildren(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x203040);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 1.6));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(1, 2, 3);
  scene.add(sun);
  const camera = new THREE.PerspectiveCamera(35, box.clientWidth / box.clientHeight, 0.01, 100);
  const controls = new OrbitControls(camera, renderer.domElement);
  const v = { THREE, GLTFLoader, renderer, scene, camera, controls, root: null, mixer: null, clock: new THREE.Clock() };
  const render = () => renderer.render(scene, camera);
  controls.addEventListener('change', render);
  v.render = render;
  window.addEventListener('resize', () => {
    renderer.setSize(box.clientWidth, box.clientHeight);
    camera.aspect = box.clientWidth / box.clientHeight;
    camera.updateProjectionMatrix();
    render();
  });
  return v;
}

async function showModel(url, id) {
  window.mgtViewer = { loaded: null, error: null, meshes: 0, vertices: 0 };
  if (health && !health.three) {
    $('viewer').replaceChildren(el('p', { class: 'note' },
      'The 3D viewer is not installed (three.js): run scripts/install_clients.sh. The downloads work.'));
    window.mgtViewer.error = 'three.js missing';
    return;
  }
  try {
    if (!viewer) viewer = await makeViewer();
    const { THREE, GLTFLoader, scene, camera, controls } = viewer;
    const gltf = await new GLTFLoader().loadAsync(url);
    if (id !== current) return;
    if (viewer.root) scene.remove(viewer.root);
    viewer.root = gltf.scene;
    scene.add(gltf.scene);
    let meshes = 0, vertices = 0;
    gltf.scene.traverse((o) => {
      if (o.isMesh) { meshes += 1; vertices += o.geometry.attributes.position.count; o.frustumCulled = false; }
    });
    const bbox = new THREE.Box3().setFromObject(gltf.scene, true);
    const size = bbox.getSize(new THREE.Vector3()), centre = bbox.getCenter(new THREE.Vector3());
    const fov = THREE.MathUtils.degToRad(camera.fov);
    const dist = 1.15 * Math.max(size.y / 2 / Math.tan(fov / 2), size.x / 2 / Math.tan(fov / 2) / camera.aspect)
      + size.z / 2;
    camera.position.copy(centre).add(new THREE.Vector3(0, 0, dist));
    camera.near = dist / 100; camera.far = dist * 10;
    camera.updateProjectionMatrix();
    controls.target.copy(centre);
    controls.update();
    viewer.mixer = null;
    if (gltf.animations.length) {  // a video's frames: play them
      viewer.mixer = new THREE.AnimationMixer(gltf.scene);
      viewer.mixer.clipAction(gltf.animations[0]).play();
      const tick = () => {
        if (!viewer.mixer || viewer.root !== gltf.scene) return;
        viewer.mixer.update(viewer.clock.getDelta());
        viewer.render();
        requestAnimationFrame(tick);
      };
      requestAnimationFrame(tick);
    }
    viewer.render();
    window.mgtViewer = { loaded: url, error: null, meshes, vertices, animations: gltf.animations.length };
    $('viewer').dataset.loaded = url;
  } catch (e) {
    window.mgtViewer.error = String(e && e.message || e);
    $('viewer').replaceChildren(el('p', { class: 'note' }, `The 3D viewer could not show the file: ${e}`));
  }
}

// ------------------------------------------------------------------------------------------ earlier results
async function refreshJobs() {
  let data;
  try { data = await (await fetch(api('/jobs'))).json(); } catch (e) { return; }
  const list = $('jobs');
  list.replaceChildren();
  for (const j of data.jobs) {
    const li = el('li', { 'data-id': j.id });
    const when = new Date(j.created * 1000).toLocaleString();
    const person = j.options && j.options.person_index != null ? ` person ${j.options.person_index}` : '';
    const a = el('a', { href: `#job=${j.id}` }, `${j.name}${person}`);
    a.addEventListener('click', (ev) => { ev.preventDefault(); showError(''); track(j.id); });
    li.append(a, document.createTextNode(` ${j.state}, ${when}`));
    if (j.state === 'done' || j.state === 'failed') {
      const rm = el('button', { type: 'button' }, 'remove');
      rm.addEventListener('click', async () => {
        await fetch(api(`/jobs/${j.id}`), { method: 'DELETE' });
        if (current === j.id) { $('result').hidden = true; $('job').hidden = true; }
        refreshJobs();
      });
      li.append(rm);
    }
    list.append(li);
  }
}

// ------------------------------------------------------------------------------------------ wiring
function wire() {
  const drop = $('drop'), input = $('file');
  input.addEventListener('change', () => { if (input.files.length) upload(input.files[0]); input.value = ''; });
  for (const ev of ['dragenter', 'dragover']) {
    drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.add('over'); });
  }
  for (const ev of ['dragleave', 'drop']) {
    drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.remove('over'); });
  }
  drop.addEventListener('drop', (e) => { if (e.dataTransfer.files.length) upload(e.dataTransfer.files[0]); });
  checkHealth();
  setInterval(checkHealth, 5000);
  refreshJobs();
  const m = location.hash.match(/job=([0-9a-f]{16})/);
  if (m) track(m[1]);
}

wire();
