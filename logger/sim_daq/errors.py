"""DAQmx error codes the fake raises, with the driver's texts (names from ``nidaqmx.error_codes.DAQmxErrors``).

Codes and their first lines are NI-DAQmx's own (NI-DAQmx C Reference, "Error Codes"; the same
table ships with nidaqmx-python as ``error_codes.DAQmxErrors``); the fake sends them the way the
NI gRPC Device Server does: an aborted call with the code in the ``ni-error`` trailing metadata,
which nidaqmx turns into ``DaqError`` (grpc-device ``source/server/converters.h``,
``nidaqmx/_grpc_interpreter.py`` ``_invoke``).
"""

from __future__ import annotations

SAMPLES_NO_LONGER_AVAILABLE = -200279
SAMPLES_NOT_YET_AVAILABLE = -200284
INVALID_DEVICE_ID = -200220
PHYSICAL_CHAN_DOES_NOT_EXIST = -200170
PHYS_CHAN_MEAS_TYPE = -200431
INVALID_ATTRIBUTE_VALUE = -200077
INVALID_TASK = -200088
DEV_CANNOT_BE_ACCESSED = -201003
RESOURCE_RESERVED = -50103  # PAL_RESOURCE_RESERVED
BUFFER_NOT_MULTIPLE_OF_EVERY_N = -200877  # BUFFER_SIZE_NOT_MULTIPLE_OF_EVERY_N_SAMPS_EVENT_INTERVAL_WHEN_DMA
INPUT_FIFO_OVERFLOW = -200361  # INPUT_FIFO_OVERFLOW_2
ACQ_STOPPED_CANT_XFER_FAST_ENOUGH = -200714
OPERATION_TIMED_OUT = -200474
DEVICE_GUID_NOT_FOUND = -88705  # DRIVER_DEVICE_GUID_NOT_FOUND_ROUTING
RUNTIME_ABORTED_ROUTING = -88709
PAL_TRANSFER_ABORTED = -50405
CANNOT_SET_PROPERTY_WHEN_TASK_RUNNING = -200557
# What the lab bench's output and bridge tasks meet (logger.lab.sim_devices).
GEN_STOPPED_TO_PREVENT_REGEN = -200290  # GEN_STOPPED_TO_PREVENT_REGEN_OF_OLD_SAMPLES
SAMPLES_CAN_NOT_YET_BE_WRITTEN = -200292
NO_MORE_SPACE = -200293
ATTRIBUTE_NOT_SUPPORTED = -200452  # ATTRIBUTE_NOT_SUPPORTED_IN_TASK_CONTEXT
MULTI_CHAN_TYPES_IN_TASK = -200559
CHAN_NOT_IN_TASK = -200486
CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING = -200479
CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK = -200478
CAN_NOT_PERFORM_OP_WHEN_NO_DEV_IN_TASK = -200477
TRIG_LINE_NOT_FOUND_ROUTING = -89125
INVALID_AO_DATA_WRITE = -200561
OUTPUT_BUFFER_EMPTY = -200462

ERROR_STRINGS = {
    SAMPLES_NO_LONGER_AVAILABLE: "Attempted to read samples that are no longer available. The requested "
    "sample was previously available, but has since been overwritten.",
    SAMPLES_NOT_YET_AVAILABLE: "Some or all of the samples requested have not yet been acquired.",
    INVALID_DEVICE_ID: "Device identifier is invalid.",
    PHYSICAL_CHAN_DOES_NOT_EXIST: "Physical channel specified does not exist on this device.",
    PHYS_CHAN_MEAS_TYPE: "Measurement type not supported by the physical channel.",
    INVALID_ATTRIBUTE_VALUE: "Requested value is not a supported value for this property. The property value "
    "may be invalid because it conflicts with another property.",
    INVALID_TASK: "Task specified is invalid or does not exist.",
    DEV_CANNOT_BE_ACCESSED: "Device cannot be accessed. Possible causes: Device is no longer present in the system.",
    RESOURCE_RESERVED: "The specified resource is reserved. The operation could not be completed as specified.",
    BUFFER_NOT_MULTIPLE_OF_EVERY_N: "Requested Every N Samples Event Interval is not supported for the given "
    "Data Transfer Mechanism and buffer size. To keep DMA or USB Bulk as the Data Transfer Mechanism, make the "
    "buffer size an even multiple of the Every N Samples Event Interval.",
    INPUT_FIFO_OVERFLOW: "Onboard device memory overflow. Because of system and/or bus-bandwidth limitations, "
    "the driver could not read data from the device fast enough to keep up with the device throughput.",
    ACQ_STOPPED_CANT_XFER_FAST_ENOUGH: "Acquisition has stopped because the driver could not transfer the data "
    "from the device to the computer memory fast enough.",
    OPERATION_TIMED_OUT: "The specified operation did not complete, because the specified timeout expired.",
    DEVICE_GUID_NOT_FOUND: "Device identifier is invalid or the device could not be found.",
    RUNTIME_ABORTED_ROUTING: "The device has been removed or is no longer responding.",
    PAL_TRANSFER_ABORTED: "Transfer aborted. The operation was canceled by the system or by a device removal.",
    CANNOT_SET_PROPERTY_WHEN_TASK_RUNNING: "Specified property cannot be set while the task is running.",
    GEN_STOPPED_TO_PREVENT_REGEN: "The generation has stopped to prevent the regeneration of old samples. Your "
    "application was unable to write samples to the background buffer fast enough to prevent old samples from "
    "being regenerated.",
    SAMPLES_CAN_NOT_YET_BE_WRITTEN: "Some or all of the samples to write could not be written to the buffer yet.",
    NO_MORE_SPACE: "There is no space in the buffer for the samples written.",
    ATTRIBUTE_NOT_SUPPORTED: "Specified property is not supported by the device or is not applicable to the task.",
    MULTI_CHAN_TYPES_IN_TASK: "Task cannot contain a channel with the specified channel type, because the task "
    "already contains channels with a different channel type.",
    CHAN_NOT_IN_TASK: "Specified channel is not in the task.",
    CAN_NOT_PERFORM_OP_WHILE_TASK_RUNNING: "Specified operation cannot be performed while the task is running.",
    CAN_NOT_PERFORM_OP_WHEN_NO_CHANS_IN_TASK: "Specified operation cannot be performed when there are no channels "
    "in the task.",
    CAN_NOT_PERFORM_OP_WHEN_NO_DEV_IN_TASK: "Specified operation cannot be performed when there are no devices in "
    "the task.",
    TRIG_LINE_NOT_FOUND_ROUTING: "Source terminal to be routed could not be found on the device.",
    INVALID_AO_DATA_WRITE: "Attempted writing analog data that is too large or too small.",
    OUTPUT_BUFFER_EMPTY: "Generation cannot be started, because the output buffer is empty.",
}

#: Codes ``--inject CODE:SAMPLE_INDEX`` accepts: what a bus-powered USB chassis on a laptop has
#: been seen to give during an acquisition (domain reference §7), plus the overwrite.
INJECTABLE_CODES = (DEV_CANNOT_BE_ACCESSED, DEVICE_GUID_NOT_FOUND, RUNTIME_ABORTED_ROUTING, PAL_TRANSFER_ABORTED,
                    INPUT_FIFO_OVERFLOW, ACQ_STOPPED_CANT_XFER_FAST_ENOUGH, OPERATION_TIMED_OUT, RESOURCE_RESERVED,
                    SAMPLES_NO_LONGER_AVAILABLE)


class DaqmxFailure(Exception):
    """An RPC fails as the driver would: ``code`` goes to the ``ni-error`` trailing metadata."""

    def __init__(self, code: int, detail: str = "", samps_per_chan_read: int | None = None):
        text = ERROR_STRINGS.get(code, f"DAQmx error {code}")
        super().__init__(f"{text}\n{detail}" if detail else text)
        self.code = code
        self.samps_per_chan_read = samps_per_chan_read


class Unimplemented(Exception):
    """The fake does not implement this RPC: it answers UNIMPLEMENTED, never success with zeros."""
