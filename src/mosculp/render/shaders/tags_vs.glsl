#version 330
uniform mat4 u_mvp;
in vec3 in_pos;
in vec2 in_tags;
flat out vec2 v_tags;
void main() {
    v_tags = in_tags;
    gl_Position = u_mvp * vec4(in_pos, 1.0);
}
