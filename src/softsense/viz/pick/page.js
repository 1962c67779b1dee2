"use strict";
const D = JSON.parse(document.getElementById("pick-data").textContent);
const NS = "http://www.w3.org/2000/svg";
const svg = document.getElementById("robot");
const chosen = [];  // candidate indices in the order clicked
let saved = false;
const counter = document.getElementById("counter");
const saveBtn = document.getElementById("save");
const hint = document.getElementById("hint");
const status = document.getElementById("status");

function fmt(v) { return (v * 100).toFixed(1); }

// Far candidates first, so nearer ones lie on top (3D); paler when further away.
const order = D.dots.map((_, i) => i).sort((a, b) => D.dots[b][2] - D.dots[a][2] || a - b);
for (const i of order) {
  const [x, y, depth] = D.dots[i];
  const c = document.createElementNS(NS, "circle");
  c.setAttribute("cx", x);
  c.setAttribute("cy", y);
  c.setAttribute("r", D.dot_radius);
  c.setAttribute("class", "cand");
  c.setAttribute("id", "cand-" + i);
  c.dataset.index = i;
  if (D.dim === 3) c.style.opacity = (1 - 0.55 * depth).toFixed(2);
  const t = document.createElementNS(NS, "title");
  t.textContent = "candidate " + i + " at (" + D.rest[i].map(fmt).join(", ") + ") cm";
  c.appendChild(t);
  c.addEventListener("click", () => toggle(i));
  svg.appendChild(c);
}

function toggle(i) {
  if (saved) return;
  const k = chosen.indexOf(i);
  hint.textContent = "";
  if (k >= 0) {
    chosen.splice(k, 1);
  } else if (chosen.length >= D.budget) {
    hint.textContent = "All " + D.budget + " sensors are chosen: click a yellow one to remove it first.";
    return;
  } else {
    chosen.push(i);
  }
  update();
}

function update() {
  // Unchosen dots in depth order, then the chosen ones on top.
  for (const i of order) {
    const el = document.getElementById("cand-" + i);
    el.classList.toggle("on", chosen.includes(i));
    if (!chosen.includes(i)) svg.appendChild(el);
  }
  for (const i of chosen) svg.appendChild(document.getElementById("cand-" + i));
  if (chosen.length === D.budget && !saved && !hint.textContent) {
    hint.textContent = "All " + D.budget + " chosen: press Save (or change your choice first).";
  }
  counter.textContent = chosen.length + " of " + D.budget + " chosen";
  counter.classList.toggle("done", chosen.length === D.budget);
  saveBtn.disabled = saved || chosen.length !== D.budget;
  document.getElementById("clear").disabled = saved || chosen.length === 0;
  document.getElementById("chosen").textContent = chosen.length
    ? "candidates " + chosen.slice().sort((a, b) => a - b).join(", ") : "none yet";
}

document.getElementById("clear").addEventListener("click", () => {
  chosen.length = 0; hint.textContent = ""; update();
});

saveBtn.addEventListener("click", async () => {
  if (chosen.length !== D.budget || saved) return;
  saveBtn.disabled = true;
  status.className = "";
  status.textContent = "saving...";
  try {
    const r = await fetch("/save", {
      method: "POST",
      headers: {"Content-Type": "application/json"},
      body: JSON.stringify({
        indices: chosen.slice().sort((a, b) => a - b),
        participant: document.getElementById("participant").value.trim(),
      }),
    });
    const answer = await r.json();
    if (!r.ok || !answer.ok) throw new Error(answer.error || ("HTTP " + r.status));
    saved = true;
    status.className = "ok";
    status.textContent = "saved to " + answer.path;
    hint.textContent = answer.stopping ? "Thank you! You can close this page." : "";
    document.getElementById("participant").disabled = true;
  } catch (e) {
    status.className = "err";
    status.textContent = "not saved: " + e.message;
  }
  update();
});

update();
