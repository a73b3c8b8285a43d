<!-- localillum's Mitsuba plugins in one scene: the `phong` and `blinnphong`
     BSDFs and the `attenuated_point` / `attenuated_spot` emitters, next to
     Mitsuba's own `point` and `directional`.
     `localillum render` evaluates the local model; `localillum mitsuba`
     renders the same file with Mitsuba's `direct` integrator (which picks one
     emitter per sample, hence the samples); `localillum reference` renders
     it one emitter at a time, which equals the local model per pixel.
     Parameters: -D exponent=40 -D width=256 -D height=192 -D spp=64 -->
<scene version="3.0.0">
  <default name="exponent" value="40"/>
  <default name="width" value="256"/>
  <default name="height" value="192"/>
  <default name="spp" value="64"/>

  <integrator type="direct">
    <boolean name="hide_emitters" value="true"/>
  </integrator>

  <sensor type="perspective" id="camera">
    <float name="fov" value="45"/>
    <transform name="to_world">
      <lookat origin="0, -7, 3.2" target="0, 0, 0.4" up="0, 0, 1"/>
    </transform>
    <sampler type="independent">
      <integer name="sample_count" value="$spp"/>
    </sampler>
    <film type="hdrfilm">
      <integer name="width" value="$width"/>
      <integer name="height" value="$height"/>
      <rfilter type="box"/>
    </film>
  </sensor>

  <emitter type="attenuated_point" id="key">
    <point name="position" value="2.5, -3, 4"/>
    <rgb name="intensity" value="30, 28, 26"/>
    <float name="constant_attenuation" value="0"/>
    <float name="linear_attenuation" value="0"/>
    <float name="quadratic_attenuation" value="1"/>
  </emitter>
  <emitter type="attenuated_spot" id="spot">
    <transform name="to_world">
      <lookat origin="-3, -2, 5" target="-0.8, 0, 0" up="0, 0, 1"/>
    </transform>
    <float name="cutoff_angle" value="25"/>
    <float name="exponent" value="4"/>
    <rgb name="intensity" value="40, 40, 48"/>
  </emitter>
  <emitter type="point" id="fill">
    <point name="position" value="-4, -5, 2"/>
    <rgb name="intensity" value="6, 7, 9"/>
  </emitter>
  <emitter type="directional" id="sun">
    <vector name="direction" value="0.3, 0.6, -1"/>
    <rgb name="irradiance" value="0.5, 0.5, 0.45"/>
  </emitter>

  <shape type="rectangle" id="floor">
    <transform name="to_world"><scale value="6"/></transform>
    <bsdf type="blinnphong" id="floor_material">
      <rgb name="diffuse_reflectance" value="0.5, 0.5, 0.5"/>
      <rgb name="specular_reflectance" value="0.05, 0.05, 0.05"/>
      <float name="exponent" value="10"/>
    </bsdf>
  </shape>
  <shape type="ply" id="red">
    <string name="filename" value="sphere.ply"/>
    <transform name="to_world">
      <scale value="0.9"/>
      <translate x="-1.3" y="0" z="0.9"/>
    </transform>
    <bsdf type="phong" id="red_material">
      <rgb name="diffuse_reflectance" value="0.7, 0.15, 0.12"/>
      <rgb name="specular_reflectance" value="0.3, 0.3, 0.3"/>
      <float name="exponent" value="$exponent"/>
    </bsdf>
  </shape>
  <shape type="ply" id="blue">
    <string name="filename" value="sphere.ply"/>
    <transform name="to_world">
      <scale value="0.9"/>
      <translate x="1.3" y="0.3" z="0.9"/>
    </transform>
    <bsdf type="blinnphong" id="blue_material">
      <rgb name="diffuse_reflectance" value="0.15, 0.25, 0.7"/>
      <rgb name="specular_reflectance" value="0.4, 0.4, 0.4"/>
      <float name="exponent" value="$exponent"/>
    </bsdf>
  </shape>
</scene>
