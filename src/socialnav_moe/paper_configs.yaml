# The architectures of the paper's checkpoints (profiles.paper.model.checkpoints), transcribed
# from each checkpoint's published config.json: only the fields that fix the parameter count and
# the layer structure; every other field takes the transformers default of its model_type.
# `python -m socialnav_moe sizes` builds the VLMs from these on the meta device (no weights, no
# download); a checkpoint folder present locally is read instead.
microsoft/phi-2:
  model_type: phi
  vocab_size: 51200
  hidden_size: 2560
  intermediate_size: 10240
  num_hidden_layers: 32
  num_attention_heads: 32
  num_key_value_heads: 32
  partial_rotary_factor: 0.4
  max_position_embeddings: 2048
  tie_word_embeddings: false
Qwen/Qwen1.5-1.8B:
  model_type: qwen2
  vocab_size: 151936
  hidden_size: 2048
  intermediate_size: 5504
  num_hidden_layers: 24
  num_attention_heads: 16
  num_key_value_heads: 16
  max_position_embeddings: 32768
  tie_word_embeddings: false
stabilityai/stablelm-2-1_6b:
  model_type: stablelm
  vocab_size: 100352
  hidden_size: 2048
  intermediate_size: 5632
  num_hidden_layers: 24
  num_attention_heads: 32
  num_key_value_heads: 32
  partial_rotary_factor: 0.25
  use_qkv_bias: true
  max_position_embeddings: 4096
  tie_word_embeddings: false
google/siglip-so400m-patch14-384:          # the vision half of the dual encoder
  model_type: siglip_vision_model
  hidden_size: 1152
  intermediate_size: 4304
  num_hidden_layers: 27
  num_attention_heads: 16
  image_size: 384
  patch_size: 14
openai/clip-vit-large-patch14-336:         # the vision half of the dual encoder
  model_type: clip_vision_model
  hidden_size: 1024
  intermediate_size: 4096
  num_hidden_layers: 24
  num_attention_heads: 16
  image_size: 336
  patch_size: 14
  projection_dim: 768
