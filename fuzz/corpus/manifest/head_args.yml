motion_model:
  target: model.conv_head_model.unet_head
  params:
    in_channel: 3
    out_channel: 3
    ch: 32
    ch_multi: "(1, 2, 2)"
    activation: null
    norm: batch
    padding_type: zeros
    use_identity: true
    num_identity_classes: 4
    final_activation: swish
diffusion:
  target: diffusion.gaussian_diffusion_noclamp.GaussianDiffusion
  params:
    noise_schedule: linear
    diffusion_steps: "1000"
    model_var_type: FIXED_LARGE
    noise_cfg:
      target: utils.noise.Disp_Noise
      params:
        dataset_path: data/HDTF
        std_scale: 0.5
