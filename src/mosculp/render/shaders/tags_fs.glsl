#version 330
flat in vec2 v_tags;
layout(location = 0) out vec2 f_tags;
void main() { f_tags = v_tags; }
