//! The bundled `facecast.vst3` in a headless VST3 host (the `vst3` bindings): class, buses (stereo
//! and mono), parameters, latency, state; speech processed in real-time and offline modes with the
//! animation received on a UDP socket.

mod common;

use std::collections::HashMap;
use std::ffi::{c_void, CStr};
use std::sync::Mutex;
use std::time::Duration;

use common::*;
use facecast_engine::Preset;
use facecast_plugin::latency_samples;
use facecast_protocol::osc::Profile;
use vst3::Steinberg::Vst::ProcessContext_::StatesAndFlags_::kPlaying;
use vst3::Steinberg::Vst::{
    AudioBusBuffers, AudioBusBuffers__type0, BusDirections_, BusInfo, IAudioProcessor,
    IAudioProcessorTrait, IComponent, IComponentTrait, IEditController, IEditControllerTrait,
    MediaTypes_, ParameterInfo, ProcessContext, ProcessData, ProcessModes_, ProcessSetup,
    SpeakerArr, SymbolicSampleSizes_,
};
use vst3::Steinberg::{
    int32, int64, kResultFalse, kResultOk, tresult, IBStream, IBStreamTrait, IPluginBaseTrait,
    IPluginFactory, IPluginFactoryTrait, PClassInfo,
};
use vst3::{Class, ComPtr, ComWrapper, Interface};

/// A memory stream for getState/setState.
struct MemStream(Mutex<(Vec<u8>, usize)>);

impl Class for MemStream {
    type Interfaces = (IBStream,);
}

impl IBStreamTrait for MemStream {
    unsafe fn read(&self, buffer: *mut c_void, n: int32, read: *mut int32) -> tresult {
        let mut s = self.0.lock().unwrap();
        let (data, pos) = &mut *s;
        let m = (n.max(0) as usize).min(data.len() - *pos);
        std::ptr::copy_nonoverlapping(data[*pos..].as_ptr(), buffer as *mut u8, m);
        *pos += m;
        if !read.is_null() {
            *read = m as int32;
        }
        kResultOk
    }
    unsafe fn write(&self, buffer: *mut c_void, n: int32, written: *mut int32) -> tresult {
        let mut s = self.0.lock().unwrap();
        let (data, pos) = &mut *s;
        let bytes = std::slice::from_raw_parts(buffer as *const u8, n.max(0) as usize);
        data.truncate(*pos);
        data.extend_from_slice(bytes);
        *pos += bytes.len();
        if !written.is_null() {
            *written = n;
        }
        kResultOk
    }
    unsafe fn seek(&self, offset: int64, mode: int32, result: *mut int64) -> tresult {
        let mut s = self.0.lock().unwrap();
        let (data, pos) = &mut *s;
        let base = match mode {
            0 => 0,
            1 => *pos as i64,
            2 => data.len() as i64,
            _ => return kResultFalse,
        };
        *pos = (base + offset).clamp(0, data.len() as i64) as usize;
        if !result.is_null() {
            *result = *pos as i64;
        }
        kResultOk
    }
    unsafe fn tell(&self, out: *mut int64) -> tresult {
        *out = self.0.lock().unwrap().1 as i64;
        kResultOk
    }
}

fn stream(data: Vec<u8>) -> ComWrapper<MemStream> {
    ComWrapper::new(MemStream(Mutex::new((data, 0))))
}

struct Module {
    factory: ComPtr<IPluginFactory>,
    cid: [i8; 16],
    // Last: every COM object is released before the library goes.
    _lib: libloading::Library,
}

fn module() -> Module {
    unsafe {
        let lib = libloading::Library::new(vst3_library()).expect("dlopen facecast.vst3");
        let entry: libloading::Symbol<unsafe extern "C" fn(*mut c_void) -> bool> =
            lib.get(b"ModuleEntry").unwrap();
        assert!(entry(std::ptr::null_mut()));
        let get: libloading::Symbol<unsafe extern "system" fn() -> *mut c_void> =
            lib.get(b"GetPluginFactory").unwrap();
        let factory = ComPtr::<IPluginFactory>::from_raw(get() as *mut IPluginFactory)
            .expect("plugin factory");
        let mut cid = None;
        for i in 0..factory.countClasses() {
            let mut info: PClassInfo = std::mem::zeroed();
            assert_eq!(factory.getClassInfo(i, &mut info), kResultOk);
            let category = CStr::from_ptr(info.category.as_ptr()).to_str().unwrap();
            let name = CStr::from_ptr(info.name.as_ptr()).to_str().unwrap();
            if category == "Audio Module Class" {
                assert_eq!(name, "facecast");
                cid = Some(info.cid);
            }
        }
        Module {
            factory,
            cid: cid.expect("an audio module class"),
            _lib: lib,
        }
    }
}

struct Instance {
    component: ComPtr<IComponent>,
    processor: ComPtr<IAudioProcessor>,
    controller: ComPtr<IEditController>,
    /// Parameter title → id.
    params: HashMap<String, u32>,
}

fn utf16(s: &[u16]) -> String {
    let end = s.iter().position(|&c| c == 0).unwrap_or(s.len());
    String::from_utf16_lossy(&s[..end])
}

impl Instance {
    fn new(m: &Module) -> Self {
        unsafe {
            let mut obj: *mut c_void = std::ptr::null_mut();
            let r = m.factory.createInstance(
                m.cid.as_ptr(),
                IComponent::IID.as_ptr() as *const _,
                &mut obj,
            );
            assert_eq!(r, kResultOk);
            let component = ComPtr::<IComponent>::from_raw(obj as *mut IComponent).unwrap();
            assert_eq!(component.initialize(std::ptr::null_mut()), kResultOk);
            let processor = component
                .cast::<IAudioProcessor>()
                .expect("IAudioProcessor");
            let controller = component
                .cast::<IEditController>()
                .expect("IEditController");
            let mut params = HashMap::new();
            for i in 0..controller.getParameterCount() {
                let mut info: ParameterInfo = std::mem::zeroed();
                assert_eq!(controller.getParameterInfo(i, &mut info), kResultOk);
                params.insert(utf16(&info.title), info.id);
            }
            Self {
                component,
                processor,
                controller,
                params,
            }
        }
    }

    fn set(&self, name: &str, normalized: f64) {
        let id = self.params[name];
        assert_eq!(
            unsafe { self.controller.setParamNormalized(id, normalized) },
            kResultOk
        );
    }

    fn get_state(&self) -> Vec<u8> {
        let s = stream(Vec::new());
        let p = s.to_com_ptr::<IBStream>().unwrap();
        assert_eq!(unsafe { self.component.getState(p.as_ptr()) }, kResultOk);
        let data = s.0.lock().unwrap().0.clone();
        data
    }

    fn set_state(&self, data: Vec<u8>) {
        let s = stream(data);
        let p = s.to_com_ptr::<IBStream>().unwrap();
        assert_eq!(unsafe { self.component.setState(p.as_ptr()) }, kResultOk);
    }

    /// Text settings: send to 127.0.0.1 as `character` with the built-in model.
    fn with_text(&self, character: &str) {
        let mut v: serde_json::Value = serde_json::from_slice(&self.get_state()).unwrap();
        let text =
            serde_json::json!({"osc_host": "127.0.0.1", "character": character, "model_path": ""});
        v["fields"]["text"] = serde_json::Value::String(text.to_string());
        self.set_state(serde_json::to_vec(&v).unwrap());
    }

    fn set_channels(&self, channels: usize) -> tresult {
        let mut arr = if channels == 1 {
            SpeakerArr::kMono
        } else {
            SpeakerArr::kStereo
        };
        let mut out = arr;
        unsafe { self.processor.setBusArrangements(&mut arr, 1, &mut out, 1) }
    }

    fn setup(&self, rate: u32, block: usize, offline: bool) -> u32 {
        unsafe {
            let mode = if offline {
                ProcessModes_::kOffline
            } else {
                ProcessModes_::kRealtime
            };
            let mut setup = ProcessSetup {
                processMode: mode as i32,
                symbolicSampleSize: SymbolicSampleSizes_::kSample32 as i32,
                maxSamplesPerBlock: block as i32,
                sampleRate: rate as f64,
            };
            assert_eq!(self.processor.setupProcessing(&mut setup), kResultOk);
            assert_eq!(self.component.setActive(1), kResultOk);
            self.processor.getLatencySamples()
        }
    }

    fn stop(&self) {
        unsafe {
            assert_eq!(self.component.setActive(0), kResultOk);
        }
    }

    /// Processes `input` while the transport plays from 0; returns the output.
    fn process(&self, rate: u32, block: usize, offline: bool, input: &[Vec<f32>]) -> Vec<Vec<f32>> {
        let channels = input.len();
        let n = input[0].len();
        let mut output = vec![vec![0.0f32; n]; channels];
        unsafe {
            assert_eq!(self.processor.setProcessing(1), kResultOk);
            let mut inb = vec![vec![0.0f32; block]; channels];
            let mut outb = vec![vec![0.0f32; block]; channels];
            let mut at = 0;
            while at < n {
                let m = block.min(n - at);
                for c in 0..channels {
                    inb[c][..m].copy_from_slice(&input[c][at..at + m]);
                }
                let mut in_ptrs: Vec<*mut f32> = inb.iter_mut().map(|b| b.as_mut_ptr()).collect();
                let mut out_ptrs: Vec<*mut f32> = outb.iter_mut().map(|b| b.as_mut_ptr()).collect();
                let mut in_bus = AudioBusBuffers {
                    numChannels: channels as i32,
                    silenceFlags: 0,
                    __field0: AudioBusBuffers__type0 {
                        channelBuffers32: in_ptrs.as_mut_ptr(),
                    },
                };
                let mut out_bus = AudioBusBuffers {
                    numChannels: channels as i32,
                    silenceFlags: 0,
                    __field0: AudioBusBuffers__type0 {
                        channelBuffers32: out_ptrs.as_mut_ptr(),
                    },
                };
                let mut ctx: ProcessContext = std::mem::zeroed();
                ctx.state = kPlaying;
                ctx.sampleRate = rate as f64;
                ctx.projectTimeSamples = at as i64;
                let mode = if offline {
                    ProcessModes_::kOffline
                } else {
                    ProcessModes_::kRealtime
                };
                let mut data = ProcessData {
                    processMode: mode as i32,
                    symbolicSampleSize: SymbolicSampleSizes_::kSample32 as i32,
                    numSamples: m as i32,
                    numInputs: 1,
                    numOutputs: 1,
                    inputs: &mut in_bus,
                    outputs: &mut out_bus,
                    inputParameterChanges: std::ptr::null_mut(),
                    outputParameterChanges: std::ptr::null_mut(),
                    inputEvents: std::ptr::null_mut(),
                    outputEvents: std::ptr::null_mut(),
                    processContext: &mut ctx,
                };
                assert_eq!(self.processor.process(&mut data), kResultOk);
                for c in 0..channels {
                    output[c][at..at + m].copy_from_slice(&outb[c][..m]);
                }
                at += m;
            }
            assert_eq!(self.processor.setProcessing(0), kResultOk);
        }
        output
    }
}

impl Drop for Instance {
    fn drop(&mut self) {
        unsafe {
            self.component.terminate();
        }
    }
}

#[test]
fn vst3_class_buses_params_latency_and_state() {
    let m = module();
    let p = Instance::new(&m);
    unsafe {
        for dir in [BusDirections_::kInput, BusDirections_::kOutput] {
            assert_eq!(
                p.component
                    .getBusCount(MediaTypes_::kAudio as i32, dir as i32),
                1
            );
            let mut info: BusInfo = std::mem::zeroed();
            assert_eq!(
                p.component
                    .getBusInfo(MediaTypes_::kAudio as i32, dir as i32, 0, &mut info),
                kResultOk
            );
            assert_eq!(info.channelCount, 2, "stereo by default");
        }
    }
    let mut names: Vec<&str> = p.params.keys().map(|s| s.as_str()).collect();
    names.sort();
    assert_eq!(names.len(), 16, "{names:?}");
    assert!(names.contains(&"Head amount"));
    assert!(names.contains(&"Preset") && names.contains(&"OSC port") && names.contains(&"Style"));
    assert!(names.contains(&"Precision bf16 (AMX)"));
    // The rig chain's switches.
    assert!(["Blinks", "Gaze", "Smoothing"]
        .iter()
        .all(|n| names.contains(n)));

    // Mono and stereo are accepted, a 5-channel layout is not.
    assert_eq!(p.set_channels(1), kResultOk);
    assert_eq!(p.set_channels(2), kResultOk);
    let mut five = 0x3f_u64 & !0x8;
    let mut out = five;
    assert_ne!(
        unsafe { p.processor.setBusArrangements(&mut five, 1, &mut out, 1) },
        kResultOk
    );

    for (norm, preset) in [
        (0.0, Preset::Quality),
        (0.5, Preset::Balanced),
        (1.0, Preset::LowLatency),
    ] {
        p.set("Preset", norm);
        for rate in [22_050u32, 48_000, 192_000] {
            let latency = p.setup(rate, 1024, false);
            eprintln!("VST3 {preset:?} at {rate} Hz: latency {latency} samples");
            assert_eq!(latency, latency_samples(preset, rate as f32));
            p.stop();
        }
    }

    p.set("Seed", 77.0 / 9999.0);
    p.set("Head motion", 0.0);
    p.with_text("vst3-state");
    let saved = p.get_state();
    let v: serde_json::Value = serde_json::from_slice(&saved).unwrap();
    assert_eq!(v["params"]["seed"]["i32"], 77);
    let q = Instance::new(&m);
    assert_ne!(q.get_state(), saved);
    q.set_state(saved.clone());
    assert_eq!(q.get_state(), saved, "state did not round-trip");
}

#[test]
fn vst3_speech_stereo_realtime_and_mono_offline() {
    let m = module();
    for (channels, rate, block, offline) in [
        (2usize, 48_000u32, 512usize, false),
        (1, 44_100, 1024, true),
    ] {
        let what = format!("{channels} ch at {rate} Hz, offline {offline}");
        let rx = Receiver::start(Profile::Arkit, "vst3");
        let p = Instance::new(&m);
        p.with_text("vst3");
        p.set("OSC port", (rx.port as f64 - 1.0) / 65534.0);
        p.set("Preset", 0.5);
        assert_eq!(p.set_channels(channels), kResultOk);
        let mono = speech(rate, 3.0);
        let input: Vec<Vec<f32>> = (0..channels)
            .map(|c| mono.iter().map(|x| x * (1.0 - 0.25 * c as f32)).collect())
            .collect();
        let latency = p.setup(rate, block, offline) as usize;
        assert_eq!(
            latency as u32,
            latency_samples(Preset::Balanced, rate as f32)
        );
        let out = p.process(rate, block, offline, &input);
        p.stop();
        for c in 0..channels {
            assert_delayed(&input[c], &out[c], latency, &what);
        }
        let want = frames_for(mono.len(), rate) as usize;
        let frames = rx.wait_for(want, Duration::from_secs(60));
        assert_eq!(frames.len(), want, "{what}: frames");
        assert_consecutive(&frames, 0, &what);
        assert!(rx.errors().is_empty(), "{what}: {:?}", rx.errors());
    }
}

/// A 60 s export as Ardour runs one: the processing was set up in real time and every `process`
/// call says offline (the wrapper keeps the set-up's mode): calls come back to back and every
/// frame 0..N−1 arrives once, in order.
#[test]
fn vst3_long_export_with_offline_only_in_process_sends_every_frame() {
    let m = module();
    let rate = 48_000u32;
    let rx = Receiver::start(Profile::Arkit, "vst3-long");
    let p = Instance::new(&m);
    p.with_text("vst3-long");
    p.set("OSC port", (rx.port as f64 - 1.0) / 65534.0);
    p.set("Preset", 0.5);
    assert_eq!(p.set_channels(1), kResultOk);
    let input = vec![long_speech(rate, 60.0)];
    p.setup(rate, 1024, false);
    p.process(rate, 1024, true, &input);
    p.stop();
    // Unloaded as soon as the render is done, as `ardour7-export` does.
    drop(p);
    let want = frames_for(input[0].len(), rate) as usize;
    let frames = rx.wait_for(want, Duration::from_secs(120));
    assert_eq!(
        frames.len(),
        want,
        "frames; receiver errors {:?}",
        rx.errors()
    );
    assert_consecutive(&frames, 0, "long export");
}
