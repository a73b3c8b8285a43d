<!-- A sphere floating over a plane, lit by one directional light: the shadow
     on the plane is small (a few % of the pixels), which is what a mean-only
     error criterion would trade away. Physically based materials (Mitsuba's
     own roughplastic / diffuse), so `localillum validate` measures the local
     model's error against Mitsuba's direct lighting.
     Parameters: -D radius=0.6 -D height=1.2 -D width=320 -D height_px=240 -->
<scene version="3.0.0">
  <default name="radius" value="0.6"/>
  <default name="height" value="1.2"/>
  <default name="width" value="320"/>
  <default name="height_px" value="240"/>

  <!-- used by `localillum mitsuba` (Mitsuba's renderer); the local model ignores it -->
  <integrator type="direct">
    <boolean name="hide_emitters" value="true"/>
  </integrator>

  <sensor type="perspective" id="camera">
    <float name="fov" value="40"/>
    <transform name="to_world">
      <lookat origin="0, -6, 3.5" target="0, 0, 0.6" up="0, 0, 1"/>
    </transform>
    <film type="hdrfilm">
      <integer name="width" value="$width"/>
      <integer name="height" value="$height_px"/>
      <rfilter type="box"/>
    </film>
  </sensor>

  <emitter type="directional" id="sun">
    <vector name="direction" value="-0.45, 0.35, -1"/>
    <rgb name="irradiance" value="3, 3, 3"/>
  </emitter>

  <shape type="rectangle" id="ground">
    <transform name="to_world"><scale value="5"/></transform>
    <bsdf type="diffuse" id="ground_material">
      <rgb name="reflectance" value="0.6, 0.6, 0.6"/>
    </bsdf>
  </shape>

  <!-- sphere.ply: a unit UV sphere (24 rings x 48 segments, vertex normals),
       a triangle mesh so that flat and Gouraud shading apply too -->
  <shape type="ply" id="ball">
    <string name="filename" value="sphere.ply"/>
    <transform name="to_world">
      <scale value="$radius"/>
      <translate x="0" y="0" z="$height"/>
    </transform>
    <bsdf type="roughplastic" id="ball_material">
      <rgb name="diffuse_reflectance" value="0.7, 0.15, 0.1"/>
      <float name="alpha" value="0.15"/>
    </bsdf>
  </shape>
</scene>
