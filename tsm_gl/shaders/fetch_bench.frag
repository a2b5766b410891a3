#version 410
// fetch_bench.frag: the speed-of-light micro-benchmark of bench.texel_fetch_limit.
// Models nothing: N_FETCH texelFetch reads of an RGBA32F texture per pixel, scattered over a
// neighbourhood the size of the TSM filter's (so caches behave as in the shade pass), summed so
// the compiler cannot drop them. Valid as a throughput figure only.
uniform sampler2D u_tex;
uniform int u_size;
out vec4 frag;
void main() {
    ivec2 c = ivec2(gl_FragCoord.xy);
    vec4 acc = vec4(0.0);
    for (int i = 0; i < N_FETCH; ++i) {
        ivec2 o = ivec2((i * 7) % 15 - 7, (i * 11) % 15 - 7) * (1 + (i >> 4));
        acc += texelFetch(u_tex, clamp(c + o, ivec2(0), ivec2(u_size - 1)), 0);
    }
    frag = acc;
}
