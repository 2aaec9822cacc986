//! espeak-ng through its C API (libespeak-ng.so.1, loaded at run time): audio and phoneme events
//! come from the same synthesis call, so every phoneme start is the exact sample where the
//! synthesizer began it (`espeak_EVENT.sample`), not an estimate.

use std::ffi::{c_char, c_int, c_uint, c_void, CString};
use std::sync::Mutex;

use anyhow::{anyhow, bail, Context, Result};

use super::phonemes::{self, Phoneme, Segment, Symbol};

const AUDIO_OUTPUT_SYNCHRONOUS: c_int = 2;
const INITIALIZE_PHONEME_EVENTS: c_int = 0x0001;
const INITIALIZE_DONT_EXIT: c_int = 0x8000;
const POS_CHARACTER: c_uint = 1;
const CHARS_UTF8: c_uint = 1;
const PARAM_RATE: c_int = 1;
const PARAM_PITCH: c_int = 3;
const PARAM_RANGE: c_int = 4;

const EVENT_LIST_TERMINATED: c_int = 0;
const EVENT_END: c_int = 5;
const EVENT_MSG_TERMINATED: c_int = 6;
const EVENT_PHONEME: c_int = 7;

/// `espeak_EVENT` from speak_lib.h (the `id` union is 8 bytes: an int, a pointer or `char[8]`).
#[repr(C)]
#[derive(Clone, Copy)]
struct Event {
    kind: c_int,
    unique_identifier: c_uint,
    text_position: c_int,
    length: c_int,
    audio_position: c_int,
    sample: c_int,
    user_data: *mut c_void,
    id: [u8; 8],
}

type SynthCallback = extern "C" fn(*mut i16, c_int, *mut Event) -> c_int;

struct Api {
    _lib: libloading::Library,
    set_voice_by_name: unsafe extern "C" fn(*const c_char) -> c_int,
    set_parameter: unsafe extern "C" fn(c_int, c_int, c_int) -> c_int,
    synth: unsafe extern "C" fn(
        *const c_void,
        usize,
        c_uint,
        c_uint,
        c_uint,
        c_uint,
        *mut c_uint,
        *mut c_void,
    ) -> c_int,
    sample_rate: u32,
    /// espeak-ng-data folder (where the voice variants live).
    data_path: std::path::PathBuf,
}

// SAFETY: the library's global state is only touched while holding ENGINE's lock.
unsafe impl Send for Api {}

/// espeak-ng keeps global state, so one engine per process, used under a lock.
static ENGINE: Mutex<Option<Api>> = Mutex::new(None);

#[derive(Default)]
struct Collector {
    samples: Vec<i16>,
    /// (sample index at the synthesizer's rate, phoneme mnemonic)
    phonemes: Vec<(i64, String)>,
    /// Sample index of the last end-of-message event.
    end: Option<i64>,
}

extern "C" fn on_synth(wav: *mut i16, count: c_int, events: *mut Event) -> c_int {
    if events.is_null() {
        return 0;
    }
    // SAFETY: espeak passes an array terminated by EVENT_LIST_TERMINATED whose user_data is the
    // `Collector` we handed to espeak_Synth; `wav` holds `count` samples.
    unsafe {
        let collector = (*events).user_data as *mut Collector;
        if collector.is_null() {
            return 0;
        }
        let collector = &mut *collector;
        let mut p = events;
        while (*p).kind != EVENT_LIST_TERMINATED {
            let e = *p;
            match e.kind {
                EVENT_PHONEME => {
                    let len = e.id.iter().position(|&b| b == 0).unwrap_or(e.id.len());
                    let name = String::from_utf8_lossy(&e.id[..len]).into_owned();
                    collector.phonemes.push((i64::from(e.sample), name));
                }
                EVENT_END | EVENT_MSG_TERMINATED => collector.end = Some(i64::from(e.sample)),
                _ => {}
            }
            p = p.add(1);
        }
        if !wav.is_null() && count > 0 {
            collector
                .samples
                .extend_from_slice(std::slice::from_raw_parts(wav, count as usize));
        }
    }
    0
}

fn load() -> Result<Api> {
    // SAFETY: loading a system library whose symbols we declare exactly as speak_lib.h does.
    unsafe {
        let lib = libloading::Library::new("libespeak-ng.so.1").context(
            "loading libespeak-ng.so.1 (install the Debian package `espeak-ng`, which brings libespeak-ng1)",
        )?;
        let init: libloading::Symbol<
            unsafe extern "C" fn(c_int, c_int, *const c_char, c_int) -> c_int,
        > = lib.get(b"espeak_Initialize")?;
        let set_cb: libloading::Symbol<unsafe extern "C" fn(SynthCallback)> =
            lib.get(b"espeak_SetSynthCallback")?;
        let set_voice_by_name = *lib.get(b"espeak_SetVoiceByName")?;
        let set_parameter = *lib.get(b"espeak_SetParameter")?;
        let synth = *lib.get(b"espeak_Synth")?;
        let info: libloading::Symbol<unsafe extern "C" fn(*mut *const c_char) -> *const c_char> =
            lib.get(b"espeak_Info")?;
        let rate = init(
            AUDIO_OUTPUT_SYNCHRONOUS,
            500,
            std::ptr::null(),
            INITIALIZE_PHONEME_EVENTS | INITIALIZE_DONT_EXIT,
        );
        if rate <= 0 {
            bail!("espeak_Initialize failed ({rate}); is espeak-ng-data installed?");
        }
        set_cb(on_synth);
        let mut path: *const c_char = std::ptr::null();
        info(&mut path);
        let data_path = if path.is_null() {
            bail!("espeak_Info returned no data path");
        } else {
            std::path::PathBuf::from(
                std::ffi::CStr::from_ptr(path)
                    .to_string_lossy()
                    .into_owned(),
            )
        };
        Ok(Api {
            data_path,
            set_voice_by_name,
            set_parameter,
            synth,
            sample_rate: rate as u32,
            _lib: lib,
        })
    }
}

/// Speech and its phoneme timeline at the synthesizer's own sample rate.
pub struct Synthesis {
    pub samples: Vec<f32>,
    pub sample_rate: u32,
    pub segments: Vec<Segment>,
    /// Where the synthesizer's last event said the audio ends, in seconds (checked against the
    /// audio length: they must agree, which is what makes the timings exact).
    pub last_event_end: f64,
    /// How much audio may legitimately follow the last event: the echo of espeak variants that
    /// declare one (`echo 140 10` in voices/!v/f2 rings on after speech ends), in seconds.
    pub echo_tail: f64,
}

/// The echo delay (ms) a variant file declares (`echo DELAY AMPLITUDE`), 0 if none.
fn echo_ms(variant_file: &str) -> f64 {
    variant_file
        .lines()
        .filter_map(|l| {
            let mut w = l.split_whitespace();
            (w.next()? == "echo").then(|| w.next()?.parse::<f64>().ok())?
        })
        .next_back()
        .unwrap_or(0.0)
}

/// Speaks `text` with `voice` (e.g. `en-gb-scotland+f3`), `rate` in words per minute, `pitch` and
/// `range` in espeak's 0–100.
pub fn synthesize(text: &str, voice: &str, rate: u32, pitch: u32, range: u32) -> Result<Synthesis> {
    let mut guard = ENGINE
        .lock()
        .map_err(|_| anyhow!("espeak engine lock poisoned"))?;
    if guard.is_none() {
        *guard = Some(load()?);
    }
    let api = guard
        .as_ref()
        .ok_or_else(|| anyhow!("espeak engine missing"))?;
    let c_voice = CString::new(voice).with_context(|| format!("voice name {voice:?}"))?;
    let c_text = CString::new(text).with_context(|| format!("text {text:?}"))?;
    let mut collector = Collector::default();
    // SAFETY: pointers live across the synchronous call; the callback only writes `collector`.
    unsafe {
        if (api.set_voice_by_name)(c_voice.as_ptr()) != 0 {
            bail!("espeak-ng has no voice `{voice}`");
        }
        for (param, value) in [
            (PARAM_RATE, rate),
            (PARAM_PITCH, pitch),
            (PARAM_RANGE, range),
        ] {
            if (api.set_parameter)(param, value as c_int, 0) != 0 {
                bail!("espeak-ng rejected parameter {param} = {value}");
            }
        }
        let status = (api.synth)(
            c_text.as_ptr() as *const c_void,
            c_text.as_bytes_with_nul().len(),
            0,
            POS_CHARACTER,
            0,
            CHARS_UTF8,
            std::ptr::null_mut(),
            &mut collector as *mut Collector as *mut c_void,
        );
        if status != 0 {
            bail!("espeak_Synth failed ({status}) for {text:?}");
        }
    }
    let sr = api.sample_rate;
    let echo = match voice.split_once('+') {
        Some((_, variant)) => {
            let file = api.data_path.join("voices").join("!v").join(variant);
            std::fs::read_to_string(&file).map_or(0.0, |t| echo_ms(&t))
        }
        None => 0.0,
    };
    drop(guard);
    let end = collector
        .end
        .ok_or_else(|| anyhow!("espeak-ng sent no end event for {text:?}"))?;
    let segments = timeline(&collector.phonemes, end, sr)?;
    Ok(Synthesis {
        samples: collector
            .samples
            .iter()
            .map(|&s| f32::from(s) / 32768.0)
            .collect(),
        sample_rate: sr,
        segments,
        last_event_end: end as f64 / f64::from(sr),
        echo_tail: echo / 1000.0,
    })
}

/// Phoneme start events → contiguous intervals ending at the end event; silence before the
/// first phoneme becomes a pause.
fn timeline(events: &[(i64, String)], end: i64, sample_rate: u32) -> Result<Vec<Segment>> {
    let sr = f64::from(sample_rate);
    let mut out: Vec<Segment> = Vec::with_capacity(events.len() + 1);
    for (i, (start, name)) in events.iter().enumerate() {
        let next = events.get(i + 1).map_or(end, |e| e.0);
        if next < *start {
            bail!("espeak-ng phoneme events out of order at `{name}` ({start} > {next})");
        }
        let phoneme = match phonemes::from_espeak(name)? {
            Symbol::Phone(p) => p,
            Symbol::Modifier => {
                // Extends the phoneme before it (or becomes part of the leading pause).
                if let Some(last) = out.last_mut() {
                    last.end = next as f64 / sr;
                    continue;
                }
                Phoneme::SIL
            }
        };
        if out.is_empty() && *start > 0 {
            out.push(Segment {
                phoneme: Phoneme::SIL,
                source: "(lead)".into(),
                start: 0.0,
                end: *start as f64 / sr,
            });
        }
        out.push(Segment {
            phoneme,
            source: name.clone(),
            start: if out.is_empty() {
                0.0
            } else {
                *start as f64 / sr
            },
            end: next as f64 / sr,
        });
    }
    let out = phonemes::tidy(out);
    phonemes::check_timeline(&out)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_become_contiguous_segments() {
        let ev = vec![
            (1080, "p".to_string()),
            (1914, "l".to_string()),
            (3386, "i:".to_string()),
            (3400, ";".to_string()),
            (5000, "_:".to_string()),
            (6000, "_".to_string()),
        ];
        let s = timeline(&ev, 7000, 22050).unwrap();
        let names: Vec<_> = s.iter().map(|s| s.phoneme).collect();
        assert_eq!(
            names,
            vec![
                Phoneme::SIL,
                Phoneme::P,
                Phoneme::L,
                Phoneme::IY,
                Phoneme::SIL
            ]
        );
        assert_eq!(s[0].end, 1080.0 / 22050.0);
        // The modifier `;` was folded into `i:`.
        assert_eq!(s[3].end, 5000.0 / 22050.0);
        assert_eq!(s.last().unwrap().end, 7000.0 / 22050.0);
    }

    #[test]
    fn echo_delay_is_read_from_variant_files() {
        assert_eq!(echo_ms("name f2\ngender female\necho 140 10\n"), 140.0);
        assert_eq!(echo_ms("name m1\nformant 0 100 100\n"), 0.0);
    }

    #[test]
    fn out_of_order_events_are_an_error() {
        let ev = vec![(100, "p".to_string()), (50, "a".to_string())];
        assert!(timeline(&ev, 200, 22050).is_err());
    }
}
