//! Diffusion: schedules, the ancestral DDPM loop, respacing, DDIM, guidance and in-painting.
