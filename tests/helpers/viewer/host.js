// The host of Foxglove Studio's App: what the desktop and web builds give it (settings, layout
// storage, data sources), kept in memory. The page opens what its URL says, as Foxglove's own
// deep links do: ?ds=remote-file&ds.url=TRACE.mcap or ?ds=foxglove-websocket&ds.url=ws://...,
// and &layout=LAYOUT.json loads that layout file (its own parameter: Foxglove selects a stored
// layout by id, so the file is stored under the id "cosim" and selected by layoutId=cosim).
"use strict";

const SETTINGS = {
  // no first-run screens, no network of its own: nothing here may reach outside the machine
  "telemetry.telemetryEnabled": false,
  "telemetry.crashReportingEnabled": false,
  "updates.enabled": false,
  "hideSignInPrompt": true,
  "ui.open-dialog-startup": false,
  "launchPreference": "web",
  "colorScheme": "dark",
  "timezone": "UTC",
};

class MemorySettings {
  constructor(values) {
    this.values = new Map(Object.entries(values));
    this.listeners = new Map();
  }
  get(key) { return this.values.get(key); }
  async set(key, value) {
    this.values.set(key, value);
    for (const listener of this.listeners.get(key) ?? []) { listener(value); }
  }
  addChangeListener(key, listener) {
    this.listeners.set(key, [...(this.listeners.get(key) ?? []), listener]);
  }
  removeChangeListener(key, listener) {
    this.listeners.set(key, (this.listeners.get(key) ?? []).filter((l) => l !== listener));
  }
}

class MemoryLayouts {
  constructor() { this.spaces = new Map(); }
  space(namespace) {
    if (!this.spaces.has(namespace)) { this.spaces.set(namespace, new Map()); }
    return this.spaces.get(namespace);
  }
  async list(namespace) { return [...this.space(namespace).values()]; }
  async get(namespace, id) { return this.space(namespace).get(id); }
  async put(namespace, layout) { this.space(namespace).set(layout.id, layout); return layout; }
  async delete(namespace, id) { this.space(namespace).delete(id); }
  async importLayouts({ fromNamespace, toNamespace }) {
    for (const layout of await this.list(fromNamespace)) { await this.put(toNamespace, layout); }
  }
}

let i18nReady = false;

async function start() {
  const studio = window;  // the bundle's exports, put on the global object by its UMD wrapper
  const url = new URL(window.location.href);
  const layouts = new MemoryLayouts();
  const layoutFile = url.searchParams.get("layout");
  if (layoutFile) {
    const response = await fetch(layoutFile);
    if (!response.ok) { throw new Error(`layout ${layoutFile}: HTTP ${response.status}`); }
    const data = await response.json();
    await layouts.put("local", {
      id: "cosim", name: layoutFile.split("/").pop(), permission: "CREATOR_WRITE",
      baseline: { data, savedAt: new Date().toISOString() }, working: undefined, syncInfo: undefined,
    });
    url.searchParams.set("layoutId", "cosim");
    // the layout provider reads the window's own URL, the deep-link hook the one handed to App
    window.history.replaceState(null, "", url.href);
  }
  if (!i18nReady) { await studio.initI18n(); i18nReady = true; }
  const app = React.createElement(studio.App, {
    deepLinks: [url.href],
    appConfiguration: new MemorySettings(SETTINGS),
    layoutStorage: layouts,
    extensionLoaders: [],
    dataSources: [new studio.RemoteDataSourceFactory(), new studio.FoxgloveWebSocketDataSourceFactory(),
                  new studio.McapLocalDataSourceFactory()],
    enableLaunchPreferenceScreen: false,
    enableGlobalCss: true,
  });
  ReactDOM.render(app, document.getElementById("root"));
}

function failed(error) {
  document.getElementById("root").textContent = `viewer host: ${error}`;
  console.error(error);
}

// The next trace in the same page, as a new App: the 56 MB bundle is parsed once (window.cosimOpen
// is what the tests' driver calls; `search` is a query string as the page's own URL takes it).
window.cosimOpen = (search) => {
  const root = document.getElementById("root");
  ReactDOM.unmountComponentAtNode(root);
  window.history.replaceState(null, "", `/${search}`);
  start().catch(failed);
};

start().catch(failed);
