-- Exports an Ardour session the way ardour7-export does (the session range, master bus, WAV at the
-- session rate), then keeps the session -- and so the plugin instance -- alive until the file
-- FC_DONE_FILE appears (scripts/ardour-bounce-test.sh creates it when `facecast monitor` has
-- counted every expected frame) or FC_HOLD_S seconds have passed. ardour7-export closes the
-- session as soon as the render ends, which drops the plugin with its engine still catching up;
-- this variant (FC_EXPORTER=lua) measures what the plugin sends when the host stays up.
-- Environment: FC_SESSION_DIR, FC_EXPORT_DIR, FC_DONE_FILE, FC_HOLD_S (default 900).

local dir = assert(os.getenv("FC_SESSION_DIR"), "FC_SESSION_DIR unset")
local out = assert(os.getenv("FC_EXPORT_DIR"), "FC_EXPORT_DIR unset")
local done = assert(os.getenv("FC_DONE_FILE"), "FC_DONE_FILE unset")
local hold = tonumber(os.getenv("FC_HOLD_S") or "900")
local name = ARDOUR.LuaAPI.path_get_basename(dir)

AudioEngine:set_backend("None (Dummy)", "", "")
AudioEngine:start(false)
local s = load_session(dir, name)
assert(s, "could not load the session " .. dir)

local t0 = ARDOUR.LuaAPI.monotonic_time()
local e = s:simple_export()
e:set_name("export")
e:set_folder(out)
-- "WAV @ session-rate" (/usr/share/ardour7/export/wav.preset)
assert(e:set_preset("75969a1c-3133-4694-864b-a1fa50e43348"), "export preset not found")
assert(e:run_export(), "export failed")
local t1 = ARDOUR.LuaAPI.monotonic_time()
print(string.format("export: %.1f s", (t1 - t0) / 1e6))

while not ARDOUR.LuaAPI.file_test(done, ARDOUR.LuaAPI.FileTest.Exists) do
  if (ARDOUR.LuaAPI.monotonic_time() - t1) / 1e6 > hold then
    print(string.format("gave up waiting after %d s", hold))
    break
  end
  ARDOUR.LuaAPI.usleep(200000)
end
print(string.format("held the session %.1f s after the export", (ARDOUR.LuaAPI.monotonic_time() - t1) / 1e6))
close_session()
