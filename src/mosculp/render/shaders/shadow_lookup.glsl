// the 5x5 PCF lookup in the lights' shadow atlas, shared by the forward and G-buffer shaders
float shadow_tap(int i, vec2 uv, float z) {
    float h = 0.5 / float(textureSize(u_shadow, 0).y);
    uv = clamp(uv, vec2(h), vec2(1.0 - h));
    return texture(u_shadow, vec3((uv.x + float(i)) / 3.0, uv.y, z));
}
float shadow_at(int i, vec3 p, vec3 n) {
    vec4 q = u_light_vp[i] * vec4(p + n * 0.004, 1.0);
    vec3 c = q.xyz / q.w * 0.5 + 0.5;
    if (c.x < 0.0 || c.x > 1.0 || c.y < 0.0 || c.y > 1.0 || c.z > 1.0) return 1.0;
    float s = 0.0;
    vec2 dt = vec2(u_light_soft[i] / float(textureSize(u_shadow, 0).y));
    for (int x = -2; x <= 2; x++) for (int y = -2; y <= 2; y++)
        s += shadow_tap(i, c.xy + vec2(x, y) * dt, c.z - 0.0015);
    return s / 25.0;
}
