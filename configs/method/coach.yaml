# Basic COACH (Algorithm 2 of the thesis): the single update on (s_t, clip(a_t + e h_t)) at each
# correction, no corrections buffer and no batch updates (buffer_size, batch_size and
# buffer_sampling_rate are not used).
name: coach
