<!--
  An example PLUS device set for trocar live (shipped with trocar: trocar/io/igtl/examples/plus_device_set.xml).

  PlusServer streams the three tracked devices trocar live reads from the tracker, on PLUS's default port 18944:

    transform name         what                                    trocar live option (its default)
    TipToTracker           sensor at the rod's tip                 tip-device TipToTracker
    WristSensorToTracker   sensor at the wrist (the shaft's        wrist-sensor-device WristSensorToTracker
                           direction there: its z axis)
    StylusTipToTracker     the master: a tracked stylus's tip      master-device StylusTipToTracker
                           (the desired tip)

  (trocar's options are written here without their two leading hyphens, which an XML comment cannot hold:
  tip-device is the option "dash dash tip-device" of trocar live; docs/openigtlink.md has them written out.)

  PLUS names a tool's transform <DataSource Id>To<ToolReferenceFrame>; StylusTipToTracker is computed by PLUS's
  transform repository from the Stylus sensor and the StylusTipToStylus pivot calibration below (replace it
  with your own: fCal's pivot calibration, or PLUS's PivotCalibration). With other names, give trocar live the
  names with the options above. The robot's measured wrist (WristToTracker) does not come from PLUS: it comes
  from the robot's own backend (the robot option of trocar live: igtl://... or dxl:...).

  Run PlusServer with this file as its config file, check the stream with
  "trocar igtl monitor igtl://127.0.0.1:18944" (three TRANSFORM devices at the tracker's rate), then run
  trocar live with the tracker igtl://127.0.0.1:18944, your robot and the geometry file
  (docs/openigtlink.md, "Connecting PLUS, step by step", gives the commands).

  Attribute names as in PLUS 2.x (PlusLibData ConfigFiles/PlusDeviceSet_Server_NDIAurora.xml is the one-tool
  version of this set); check them against your PLUS version's documentation. The serial port and the sensor
  ports are those of your NDI Aurora. SendValidTransformsOnly="false": PLUS sends a tool out of view with its
  TransformStatus, so trocar sees the drop-out (its controller falls back) instead of silence.
-->
<PlusConfiguration version="2.1">

  <DataCollection StartupDelaySec="1.0">
    <DeviceSet
      Name="PlusServer: NDI Aurora, tip + wrist sensor + stylus, for trocar live"
      Description="Streams TipToTracker, WristSensorToTracker and StylusTipToTracker over OpenIGTLink on port 18944 for trocar live."
    />
    <Device
      Id="TrackerDevice"
      Type="AuroraTracker"
      SerialPort="4"
      AcquisitionRate="50"
      ToolReferenceFrame="Tracker" >
      <DataSources>
        <DataSource Type="Tool" Id="Tip" PortName="0" />
        <DataSource Type="Tool" Id="WristSensor" PortName="1" />
        <DataSource Type="Tool" Id="Stylus" PortName="2" />
      </DataSources>
      <OutputChannels>
        <OutputChannel Id="TrackerStream">
          <DataSource Id="Tip" />
          <DataSource Id="WristSensor" />
          <DataSource Id="Stylus" />
        </OutputChannel>
      </OutputChannels>
    </Device>
  </DataCollection>

  <CoordinateDefinitions>
    <!-- the stylus's tip in the stylus sensor's frame (mm): a placeholder, replace it with your pivot calibration -->
    <Transform From="StylusTip" To="Stylus"
      Matrix="
        1 0 0 0
        0 1 0 0
        0 0 1 0
        0 0 0 1" />
  </CoordinateDefinitions>

  <PlusOpenIGTLinkServer
    MaxNumberOfIgtlMessagesToSend="1"
    MaxTimeSpentWithProcessingMs="50"
    ListeningPort="18944"
    SendValidTransformsOnly="false"
    OutputChannelId="TrackerStream" >
    <DefaultClientInfo>
      <MessageTypes>
        <Message Type="TRANSFORM" />
      </MessageTypes>
      <TransformNames>
        <Transform Name="TipToTracker" />
        <Transform Name="WristSensorToTracker" />
        <Transform Name="StylusTipToTracker" />
      </TransformNames>
    </DefaultClientInfo>
  </PlusOpenIGTLinkServer>

</PlusConfiguration>
