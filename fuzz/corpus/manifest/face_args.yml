motion_model:
  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask
  params:
    in_channel: 30
    out_channel: 30
    ch: 16
    ch_multi: [1, 2]
    activation: swish
    norm: None
    padding_type: reflect
    num_identity_classes: 8
    dec_model: decoder_2layer_block_w_audio_new_layers
diffusion:
  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion
  params:
    noise_schedule: cosine
    diffusion_steps: 500
    model_mean_type: ModelMeanType.START_X
    model_var_type: FIXED_SMALL
    rescale_timesteps: false
    noise_cfg:
      target: utils.noise.random_Noise
      params:
        std_scale: 1.0
