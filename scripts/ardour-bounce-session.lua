-- Builds the Ardour session that scripts/ardour-bounce-test.sh exports: one mono audio track
-- ("speech") with the facecast VST3 on it, in a new 48 kHz session. Run by ardour7-lua (headless,
-- the Dummy backend), configured through the environment:
--   FC_SESSION_DIR   the session folder to create (its basename is also the session's name)
--   FC_PLUGIN_UID    the plugin's VST3 class id (facecast: 6661636563617374506C7567696E3031)
-- Ardour 7's Lua has no file import without the GUI, and it exposes only a VST3 plugin's
-- automatable parameters (OSC port and Preset are not), so the shell script adds the clip's
-- source and region and sets port and preset in the saved plugin state afterwards.

local dir = assert(os.getenv("FC_SESSION_DIR"), "FC_SESSION_DIR unset")
local uid = os.getenv("FC_PLUGIN_UID") or "6661636563617374506C7567696E3031"
local name = ARDOUR.LuaAPI.path_get_basename(dir)

AudioEngine:set_backend("None (Dummy)", "", "")
AudioEngine:start(false)

local s = create_session(dir, name, 48000)
assert(s, "could not create the session " .. dir)

local tracks = s:new_audio_track(1, 2, nil, 1, "speech",
  ARDOUR.PresentationInfo.max_order, ARDOUR.TrackMode.Normal, true)
local track = tracks:front()
assert(track, "could not add the audio track")

-- Headless, the track's outputs are not auto-connected before the save: connect them to the master
-- bus (the export renders the master's outputs).
local master = s:master_out()
for c = 0, 1 do
  local port = track:output():audio(c)
  local dest = master:input():audio(c):name()
  port:connect(dest)
  assert(port:connected_to(dest), "could not connect " .. port:name() .. " to " .. dest)
end

local proc = ARDOUR.LuaAPI.new_plugin(s, uid, ARDOUR.PluginType.VST3, "")
assert(not proc:isnil(), "VST3 plugin " .. uid .. " not found (was the bundle scanned, VST3_PATH set?)")
assert(track:add_processor_by_index(proc, 0, nil, true) == 0, "could not add the plugin to the track")

-- The automatable parameters Ardour shows, by control index (the order set_processor_param uses).
local plugin = proc:to_insert():plugin(0)
local ctl = 0
local index = {}
for i = 0, plugin:parameter_count() - 1 do
  if plugin:parameter_is_control(i) and plugin:parameter_is_input(i) then
    index[plugin:parameter_label(i)] = ctl
    ctl = ctl + 1
  end
end
-- Frames only for the transport's rolling: the engine must not stream the silence heard while the
-- session loads before the export (a stream that would start at index 0 as well).
local only = index["Send only while playing"]
assert(only, "no 'Send only while playing' parameter")
assert(ARDOUR.LuaAPI.set_processor_param(proc, only, 1), "could not set 'Send only while playing'")
assert(ARDOUR.LuaAPI.set_processor_param(proc, index["Enable"], 1), "could not set 'Enable'")

s:save_state("", false, false, false, false, false)
print("session " .. dir .. " saved: track 'speech', plugin " .. proc:name())
close_session()
