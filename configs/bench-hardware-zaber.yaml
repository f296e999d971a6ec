# A bench file for a bench whose stage is driven by Zaber devices over Zaber's
# ASCII protocol (docs/reference.md §12, `driver: zaber`): three HG-C laser
# displacement sensors on a Modbus RTU analog-input module and grating-ruler
# encoders on a Modbus RTU counter module (one RS-485 line), as in
# bench-hardware-example.yaml, and three Zaber linear stages (X-LSM or
# similar) on one daisy chain, or three axes of one Zaber controller (X-MCC).
#
# Commission it step by step:
#   orthod devices read bench-hardware-zaber.yaml           # nothing moves
#   orthod devices read bench-hardware-zaber.yaml --wire-log wire.log
#   orthod devices home bench-hardware-zaber.yaml           # `home` on every axis
#   orthod devices move bench-hardware-zaber.yaml --to 25,25,25
# Unknown keys are errors; every length is in mm.

name: bench-zaber

buses:
  # One entry per serial line. Devices naming the same bus share it: one
  # owner serialises their requests. Ports go through pyserial's
  # serial_for_url: /dev/ttyUSB0, COM3, socket://host:port (a Zaber device's
  # TCP port, or `orthod simbench`), rfc2217://host:port.
  rs485:
    port: /dev/ttyUSB0
    baudrate: 9600        # the modules' setting (ADAM-4000 default 9600); default 9600
    parity: N             # N | E | O, as set on the modules; default N
    stopbits: 1           # 1 | 2; default 1
    timeout_s: 0.2        # longest wait for one reply; default 0.2 s
    retries: 2            # retries of a transient failure (no reply, bad CRC,
                          # Modbus exception 6 busy); each retry is an event in
                          # the run's events.jsonl; default 2
  zaber:
    port: /dev/ttyUSB1    # the first device of the Zaber chain (the others are
                          # daisy-chained behind it), opened exclusively. Opening
                          # reads settings and warnings only: nothing is homed,
                          # cleared or moved by `devices read`
    baudrate: 115200      # Zaber ASCII's default (comm.rs232.baud); default
                          # 115200 on a bus used by a zaber stage
    timeout_s: 0.5        # longest wait for one reply line; a move's wait for
                          # idle is its duration at the devices' maxspeed and
                          # accel × 1.5 + 5 s
    retries: 2            # a reply that does not come, or whose checksum fails,
                          # is asked again (every command orthod sends is safe to
                          # repeat: absolute moves, gets, stop); default 2

sensors:
  driver: hgc-modbus-ai   # HG-C 0–5 V outputs wired to an analog-input module
  bus: rs485
  device_id: 1            # the module's Modbus address; default 1
  function: 3             # 3: holding registers (ADAM-4017+), 4: input registers
                          # (some firmware); default 3. One request reads the
                          # span from the lowest to the highest channel below
                          # (register = channel).
  encoding: offset-binary # how the module codes volts:
                          #   offset-binary    V = lo + raw·(hi−lo)/65535
                          #   twos-complement  V = int16(raw)·hi/32767
  input_range_v: [-5.0, 5.0]   # the module's input range setting
  # A channel at or above 5.0 V, or at either end of the code range, is out of
  # range (the HG-C drives ~5.2 V in alarm): an error naming the sensor, never
  # a number. reading_mm = sign·(offset_mm + mm_per_volt·V).
  channels:
    a:                    # sensor A, looks at face A of the gauge block (reading u)
      channel: 0
      model: HG-C1050     # 50 ± 15 mm: preset mm_per_volt = 2R/5 = 6.0, offset_mm = −R = −15
      # explicit values override the preset, e.g. after calibrating the
      # sensor's analog scaling against a gauge:
      mm_per_volt: 6.0
      offset_mm: -15.0
      sign: 1             # choose it so that the reading grows as the stage moves +
                          # along this sensor's axis (a: x, b: y, c: z); the pre-flight
                          # range check predicts readings that way, and it keeps the
                          # measurement frame right-handed
    b: {channel: 1, model: HG-C1050}   # sensor B (reading v)
    c: {channel: 2, model: HG-C1050}   # sensor C (reading w)
    # models: HG-C1030 (30±5), HG-C1050 (50±15), HG-C1100 (100±35),
    #         HG-C1200 (200±80), HG-C1400 (400±200)

encoders:
  driver: modbus-counter  # 32-bit quadrature counter module on the same line
  bus: rs485
  device_id: 2            # must differ from the analog module's
  function: 4             # 3 holding | 4 input registers; default 3
  word_order: little      # little: first register is the low word (Advantech);
                          # big: first register is the high word (Leadshine)
  counts_per_mm: 10000    # 0.1 µm rulers with ×1 counting; check the ruler's
                          # signal period and the module's quadrature multiplier
  channels:               # first register of each axis's pair (signed 32-bit;
                          # a count that wraps through zero reads negative)
    x: {register: 0}
    y: {register: 2}
    z: {register: 4}
  # Alternatively, a DRO readout box on its own RS-232 bus (it answers `R`
  # with `X+123.4567 Y-0.1230 Z+5.0000`):
  #   driver: dro-ascii
  #   bus: dro

stage:
  driver: zaber           # Zaber ASCII (firmware 6.06+ / 7): `/device axis id command`
  bus: zaber
  axes:                   # which device and axis each stage axis is. Three devices
                          # on one daisy chain: devices 1, 2, 3, axis 1 each (the
                          # device numbers Zaber Launcher or `/renumber` gave them).
                          # Three axes of one controller: device 1, axes 1, 2, 3.
    x: {device: 1, axis: 1, microstep_mm: 0.000047625}
    y: {device: 2, axis: 1, microstep_mm: 0.000047625}
    z: {device: 3, axis: 1, microstep_mm: 0.000047625}
                          # microstep_mm: the length of one microstep of that
                          # stage (its datasheet: lead / (full steps per turn ×
                          # resolution); 0.047625 µm for an X-LSM at 64
                          # microsteps/step). The devices count positions in
                          # microsteps but do not say how long one is. A target is
                          # sent as the nearest microstep (`move abs N`), and the
                          # campaign's position_tolerance_mm must be at least one
                          # microstep.
  feed_mm_min: 300        # the bench's intended feed; default 300. The devices move
                          # at their own maxspeed (orthod never writes device
                          # settings: set maxspeed with Zaber Launcher); a feed above
                          # an axis's maxspeed warns, naming both
  travel_mm:              # the box every target must lie in (refused before
    x: [0, 50]            # anything is sent, exit 2 naming the axis and the limit);
    y: [0, 50]            # it must lie inside each axis's limit.min..limit.max as
    z: [0, 50]            # the device reports it (a travel outside them is refused
                          # when the stage connects, and by `orthod check`, naming both).
                          # Optional: left out, the box is each axis's limit.min..limit.max
  home_on_start: false    # true: `home` every axis when the stage first connects.
                          # false: an axis without a reference position (warning
                          # WR/WH, e.g. after power-up) is refused, naming it:
                          # home with `orthod devices home` first
  checksums: false        # true: every command carries the protocol's LRC checksum
                          # (`:CC`); replies are verified whenever they carry one

# Warnings are read by their meaning: a stall (FS), an unexpected limit (WL) or
# an encoder fault (FQ) mid-move ends the move at once (exit 1, naming the
# axis), the other axes stopped with `stop`; the next connect clears the
# warning, homes every axis (the position may be off by what slipped) and says
# so in the run's events. A disabled driver (FD, FO, FH) is
# refused, never re-enabled behind the operator. Every stop (Ctrl-C, SIGTERM,
# an abort, a fault) is `stop` on every axis (decelerate, keep the position);
# `estop` only when an axis is still moving after its deceleration bound.

# Record every frame on every bus (hex, UTC timestamp, direction) to this file;
# the --wire-log FILE option of `orthod run` / `orthod devices` overrides it.
# wire_log: wire.log
