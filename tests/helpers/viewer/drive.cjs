// Drives the viewer in Debian's Chromium through playwright-core, for tests/helpers/viewer:
// one browser for the whole test session, one page at a time. Commands come as JSON lines on
// stdin, each answered by one JSON line on stdout:
//   {"cmd": "open", "url": U}              the page at U (the host page with a deep link)
//   {"cmd": "observe", "dir": D, "tag": T, "shoot": [P, ...]}
//       what a person sees: the problem list, the topics, each panel's id, text and (for the
//       panels whose id starts with a P) its screenshot D/T-<id>.png
//   {"cmd": "play"}                        the Play button: a person watching the run (a seek shows
//                                          one message per topic)
//   {"cmd": "quit"}
// The page's console errors and failed requests come back with each observation; with
// COSIM_VIEWER_CONSOLE=FILE every console message of the page is appended to FILE (to debug).
// A page that has the host loaded opens the next trace as a new App in itself (window.cosimOpen
// of host.js): the 56 MB bundle is parsed once, the first page ~20 s, each next one ~5 s here.
"use strict";

const fs = require("fs");
const path = require("path");
const readline = require("readline");

const [modules, executable] = process.argv.slice(2);
const { chromium } = require(path.join(modules, "playwright-core"));

const VIEWPORT = { width: 1280, height: 800 };  // software WebGL draws every pixel on the CPU
let browser;
let page;
let consoleErrors = [];

async function open(url) {
  if (page && !page.isClosed() && (await page.evaluate(() => typeof window.cosimOpen === "function"))) {
    // the same page, a new App: the bundle is parsed once
    consoleErrors = [];
    const search = new URL(url).search;
    await page.evaluate((s) => window.cosimOpen(s), search);
    return {};
  }
  if (page) { await page.close(); }
  consoleErrors = [];
  page = await browser.newPage({ viewport: VIEWPORT });
  page.setDefaultTimeout(60000);  // a click waits while the page is busy loading a trace
  page.on("console", (m) => {
    if (m.type() === "error") { consoleErrors.push(m.text().slice(0, 500)); }
    if (process.env.COSIM_VIEWER_CONSOLE) {
      fs.appendFileSync(process.env.COSIM_VIEWER_CONSOLE, `${m.type()} ${m.text().slice(0, 800)}\n`);
    }
  });
  page.on("pageerror", (e) => consoleErrors.push(`page error: ${String(e).slice(0, 500)}`));
  // the 56 MB bundle takes long to parse on a loaded machine: `observe` polls for what shows
  await page.goto(url, { waitUntil: "commit", timeout: 120000 });
  return {};
}

async function problems() {
  // the data source sidebar's "Problems" tab: its count badge, and its list when there is one
  const tab = page.getByRole("tab", { name: /^Problems/ });
  if ((await tab.count()) === 0) { return null; }
  const label = (await tab.first().innerText()).trim();
  if (label === "Problems") { return []; }  // no count badge: none
  await tab.first().click();
  const list = await page.locator("li").allInnerTexts();
  await page.getByRole("tab", { name: /^Topics/ }).first().click();
  const found = list.map((t) => t.trim()).filter((t) => t.length > 0);
  return found.length > 0 ? found : [`${label.replace(/\s+/g, " ")} (the list did not show)`];
}

async function topics() {
  const text = await page.locator("body").innerText();
  return [...new Set(text.match(/cosim\/[A-Za-z0-9_.\-]+\/[A-Za-z0-9_/\-]+/g) ?? [])];
}

// Each panel's id, box, text and the boxes (relative to the panel) of what is drawn over a plot
// and is not a curve (its buttons, the legend), read in one call: a page busy with a live run
// answers each call slowly, so one round trip, not one per element
function panelsOnPage() {
  const panels = [];
  for (const panel of document.querySelectorAll('[data-testid^="panel-mouseenter-container "]')) {
    const box = panel.getBoundingClientRect();
    if (box.width < 2 || box.height < 2) { continue; }
    const legends = [];
    for (const item of panel.querySelectorAll("button, [class*='legend' i]")) {
      const b = item.getBoundingClientRect();
      if (b.width > 0 && b.height > 0) { legends.push([b.x - box.x, b.y - box.y, b.width, b.height]); }
    }
    panels.push({
      id: panel.getAttribute("data-testid").replace("panel-mouseenter-container ", ""),
      box: { x: box.x, y: box.y, width: box.width, height: box.height },
      text: panel.innerText, legends,
    });
  }
  return panels;
}

async function observe(dir, tag, shoot) {
  const found = { problems: await problems(), topics: await topics(), panels: [] };
  for (const { id, box, text, legends } of await page.evaluate(panelsOnPage)) {
    const shot = path.join(dir, `${tag}-${id.replace(/[^A-Za-z0-9_-]/g, "_")}.png`);
    if (shoot.some((prefix) => id.startsWith(prefix))) {
      // the page's pixels in the panel's box: an element screenshot first waits for the element
      // to be still, which a busy page (a trace loading, a live run) may never be
      await page.screenshot({ path: shot, clip: box, timeout: 60000 });  // tried again by look()
    }
    found.panels.push({ id, text, shot, size: [box.width, box.height], legends });
  }
  found.errors = consoleErrors.slice(0, 50);
  return found;
}

async function play() {
  // the playback bar's Play button, as a person clicks it: the click waits while the button is
  // disabled (the player not ready yet), where a key press would be lost
  await page.locator('button[title="Play"]').first().click({ timeout: 120000 });
}

async function handle(command) {
  switch (command.cmd) {
    case "open": return open(command.url);
    case "observe": return observe(command.dir, command.tag, command.shoot ?? []);
    case "play": await play(); break;
    case "quit": await browser.close(); process.exit(0); break;
    default: throw new Error(`unknown command ${command.cmd}`);
  }
  return {};
}

async function main() {
  browser = await chromium.launch({
    executablePath: executable,
    // software WebGL for the 3D panel: the machines have no GPU
    args: ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
  });
  process.stdout.write(JSON.stringify({ ready: browser.version() }) + "\n");
  const lines = readline.createInterface({ input: process.stdin });
  for await (const line of lines) {
    let answer;
    try {
      answer = { ok: true, ...(await handle(JSON.parse(line))) };
    } catch (error) {
      answer = { ok: false, error: String(error && error.stack ? error.stack : error).slice(0, 2000) };
    }
    process.stdout.write(JSON.stringify(answer) + "\n");
  }
  await browser.close();
}

main().catch((error) => {
  process.stdout.write(JSON.stringify({ ok: false, error: String(error) }) + "\n");
  process.exit(1);
});
